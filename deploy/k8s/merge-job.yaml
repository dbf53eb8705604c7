# Merges the shards of eval-job.yaml into /out/merged (no GPU). Apply once that Job is complete;
# it exits non-zero, naming them, when a shard is incomplete or missing.
apiVersion: batch/v1
kind: Job
metadata:
  name: sccloc-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: scc-loc:latest
          env:
            - name: SHARDS
              value: "4"
          command: ["/bin/sh", "-c"]
          args:
            - |
              dirs=""
              for i in $(seq 1 "$SHARDS"); do dirs="$dirs /out/shard-$i-of-$SHARDS"; done
              exec sccloc merge $dirs --out /out/merged --force
          volumeMounts:
            - { name: out, mountPath: /out }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: sccloc-out }
