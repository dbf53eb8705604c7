# Sharded `sccloc eval` as a Kubernetes Indexed Job: pod K (JOB_COMPLETION_INDEX, 0-based) runs
# shard K+1 of N into /out/shard-(K+1)-of-N on a shared volume; then apply merge-job.yaml:
#   kubectl apply -f deploy/k8s/eval-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/sccloc-eval
#   kubectl apply -f deploy/k8s/merge-job.yaml
# N is `completions` here and SHARDS in both files: change them together. The image is
# deploy/Dockerfile's; the dataset and output volumes are PersistentVolumeClaims you provide
# (the output one ReadWriteMany, as every pod writes its own folder in it).
apiVersion: batch/v1
kind: Job
metadata:
  name: sccloc-eval
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  # A pod evicted or preempted gets SIGTERM (sccloc writes what it has, exits 143); its
  # replacement resumes the shard (--resume).
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      terminationGracePeriodSeconds: 120
      containers:
        - name: eval
          image: scc-loc:latest
          env:
            - name: SHARDS
              value: "4"
            - name: REGION
              value: "demo"
            - name: EVAL_ARGS
              value: "--split test"
          command: ["/bin/sh", "-c"]
          # Exit 1 (some queries failed, the shard complete) is a result, not a pod failure.
          args:
            - |
              I=$((JOB_COMPLETION_INDEX + 1))
              sccloc eval --root /data --region "$REGION" --shard "$I/$SHARDS" --resume \
                --out "/out/shard-$I-of-$SHARDS" $EVAL_ARGS
              rc=$?; [ "$rc" -le 1 ] && exit 0; exit "$rc"
          resources:
            limits:
              nvidia.com/gpu: 1
          volumeMounts:
            - { name: data, mountPath: /data, readOnly: true }
            - { name: out, mountPath: /out }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: sccloc-data, readOnly: true }
        - name: out
          persistentVolumeClaim: { claimName: sccloc-out }
