//! `sccloc eval`'s outputs as a run goes (issue 23): refused and bad inputs before any work,
//! failures counted honestly, a SIGTERM'd run resumed to the summary of an uninterrupted one,
//! and two shards merged to the same figures. On the shipped demo scene with `--limit 3`
//! (about 3 s a query on lavapipe).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

const LIMIT: &str = "3";

fn scene() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sccloc_evalio_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn sccloc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sccloc"))
}

/// `sccloc eval` on `root`'s demo region into `out`, with `extra` arguments.
fn eval(root: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = sccloc();
    c.args(["eval", "--quiet", "--region", "demo", "--limit", LIMIT, "--root"]).arg(root).arg("--out").arg(out).args(extra);
    c
}

fn run(mut c: Command) -> Output {
    let o = c.output().expect("run sccloc");
    eprintln!("{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json")).expect("summary.json parses")
}

fn records(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("results.jsonl")).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// The figures that must not depend on how the run was cut up (not times, memory or dates).
fn metrics(s: &Value) -> Value {
    let keys = [
        "n_queries",
        "n_expected",
        "complete",
        "failures",
        "failures_by_reason",
        "recall_at",
        "acc_at",
        "acc_at_5",
        "acc_at_10",
        "acc_at_20",
        "mean_error_m",
        "sd_error_m",
        "median_error_m",
        "yaw_error_deg",
        "pitch_error_deg",
        "alt_error_m",
        "per_place",
    ];
    Value::Object(keys.iter().map(|k| (k.to_string(), s[*k].clone())).collect())
}

/// One uninterrupted run, shared by the tests that compare against it.
fn baseline() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let out = tmp("baseline");
        let o = run(eval(&scene(), &out, &["--acc-radii", "1,3,5,10,20,50"]));
        assert_eq!(o.status.code(), Some(0), "baseline run failed");
        let s = summary(&out);
        assert_eq!((s["n_queries"].as_u64(), s["complete"].as_bool()), (Some(3), Some(true)));
        assert_eq!(s["acc_at"].as_object().unwrap().len(), 6);
        assert!(s["yaw_error_deg"]["n"].as_u64() == Some(3) && s["alt_error_m"]["n"].as_u64() == Some(3), "{s}");
        assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap().lines().count(), 4, "header + 3 rows");
        assert_eq!(s["per_place"]["p1"]["n_queries"].as_u64(), Some(3), "{s}");
        for f in ["acc_vs_radius.png", "error_cdf.png"] {
            assert!(out.join(f).is_file(), "{f}");
        }
        out
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

/// The demo scene with its metadata list edited by `edit`.
fn scene_with(tag: &str, edit: impl FnOnce(&mut Vec<Value>)) -> PathBuf {
    let root = tmp(tag);
    copy_dir(&scene(), &root);
    let p = root.join("Data/metadata/test_Thermal.json");
    let mut v: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    root
}

#[test]
fn bad_inputs_fail_before_any_work_with_exit_code_2() {
    let out = tmp("refuse");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "keep").unwrap();
    let o = run(eval(&scene(), &out, &[]));
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not empty") && err.contains("--resume") && err.contains("--force"), "{err}");
    assert!(!out.join("run.json").exists(), "a refused run wrote nothing");
    // An --out that cannot be a folder.
    let o = run(eval(&scene(), &out.join("notes.txt"), &[]));
    assert_eq!(o.status.code(), Some(2));
    for bad in [&["--shard", "3/2"][..], &["--acc-radii", "5,-1"], &["--resume", "--force"]] {
        let o = run(eval(&scene(), &tmp("usage"), bad));
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
    }
    // Two entries of one name: an error naming it.
    let root = scene_with("dup", |v| {
        let first = v[0].clone();
        v.push(first);
    });
    let dup_out = tmp("dup_out");
    let o = run(eval(&root, &dup_out, &[]));
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("SIM_0001.JPG twice"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&dup_out);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn unreadable_queries_are_failures_in_the_figures() {
    // Entry 0 has no latitude, entry 1 names a missing image, entry 2 is fine: three queries
    // asked for, two failures charged 1000 m, exit code 1 (complete, some failed).
    let root = scene_with("unreadable", |v| {
        v[0].as_object_mut().unwrap().remove("lat");
        v[1]["name"] = Value::String("./Data/Thermal-UAV/test/demo/p1/Thermal/MISSING.JPG".into());
    });
    let out = tmp("unreadable_out");
    let o = run(eval(&root, &out, &[]));
    assert_eq!(o.status.code(), Some(1));
    let s = summary(&out);
    assert_eq!((s["n_queries"].as_u64(), s["n_expected"].as_u64(), s["failures"].as_u64()), (Some(3), Some(3), Some(2)), "{s}");
    assert_eq!(s["failures_by_reason"], serde_json::json!({"bad_telemetry": 1, "image_unreadable": 1}), "{s}");
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("failures by reason  bad_telemetry 1, image_unreadable 1"), "{table}");
    assert!(s["acc_at_20"].as_f64().unwrap() <= 100.0 / 3.0 + 1e-9, "{s}");
    assert!(s["mean_error_m"].as_f64().unwrap() > 600.0, "{s}");
    let r = records(&out);
    assert!(r[0]["error"].as_str().unwrap().contains("lat") && r[1]["error"].as_str().unwrap().contains("image not found"), "{r:?}");
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&out);
}

#[cfg(unix)]
#[test]
fn sigterm_then_resume_gives_the_uninterrupted_summary() {
    let want = summary(baseline());
    let out = tmp("killed");
    let mut child = eval(&scene(), &out, &["--acc-radii", "1,3,5,10,20,50"]).spawn().expect("start sccloc eval");
    // SIGTERM once the first record is on disk.
    let t0 = Instant::now();
    while records(&out).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no record after 120 s");
        if let Some(s) = child.try_wait().unwrap() {
            panic!("sccloc eval ended before it was signalled: {s}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let st = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("run kill");
    assert!(st.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(143), "SIGTERM: exit 128 + 15");
    assert!(!out.join(LOCK).exists(), "the lock is released on the signal path");
    let s = summary(&out);
    assert_eq!(s["complete"], false, "{s}");
    let done = s["n_queries"].as_u64().unwrap();
    assert!((1..3).contains(&done), "{done} queries done when interrupted");
    assert_eq!(records(&out).len() as u64, done);
    // A resume under another seed is refused, naming the fingerprints.
    let o = run(eval(&scene(), &out, &["--resume", "--noise-seed", "8"]));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("fingerprint"));
    let o = run(eval(&scene(), &out, &["--resume", "--acc-radii", "1,3,5,10,20,50"]));
    assert_eq!(o.status.code(), Some(0));
    let s = summary(&out);
    assert_eq!(metrics(&s), metrics(&want));
    assert_eq!(records(&out).len(), 3);
    assert_eq!(s["run"]["fingerprint"], want["run"]["fingerprint"]);
    let _ = std::fs::remove_dir_all(&out);
}

/// The lock file of an output folder (scc_loc::util::lock::LOCK_FILE).
const LOCK: &str = ".sccloc.lock";

#[cfg(target_os = "linux")]
#[test]
fn one_run_at_a_time_writes_an_out_folder() {
    // A live owner (a process of ours that is still running): refused, naming folder and pid.
    let out = tmp("locked");
    std::fs::create_dir_all(&out).unwrap();
    let mut owner = Command::new("sleep").arg("60").spawn().unwrap();
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap().trim().to_string();
    let lock =
        |pid: u32| serde_json::json!({"pid": pid, "host": host, "started": "2026-12-21T00:00:00Z", "proc_start": null, "command": "sccloc eval"}).to_string();
    std::fs::write(out.join(LOCK), lock(owner.id())).unwrap();
    let o = run(eval(&scene(), &out, &[]));
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&out.display().to_string()) && err.contains(&format!("process {}", owner.id())), "{err}");
    assert!(!out.join("run.json").exists(), "a refused run wrote nothing");
    // Merge takes the same lock.
    let o = run({
        let mut c = sccloc();
        c.args(["merge", "--out"]).arg(&out).arg(baseline());
        c
    });
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains(&format!("process {}", owner.id())));
    // The owner gone: its lock is stale, taken over with a note, and released when the run
    // ends (here at once, on a dataset error).
    owner.kill().unwrap();
    owner.wait().unwrap();
    let o = run({
        let mut c = sccloc();
        c.args(["eval", "--quiet", "--region", "nowhere", "--root"]).arg(scene()).arg("--out").arg(&out);
        c
    });
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("took over the stale lock") && err.contains(&format!("process {}", owner.id())) && err.contains("nowhere"), "{err}");
    assert!(!out.join(LOCK).exists(), "released on the error path");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn two_shards_merged_give_the_one_run_summary() {
    let want = summary(baseline());
    let base = tmp("shards");
    let dirs: Vec<PathBuf> = (1..=2).map(|i| base.join(format!("shard{i}"))).collect();
    for (i, d) in dirs.iter().enumerate() {
        let o = run(eval(&scene(), d, &["--shard", &format!("{}/2", i + 1), "--acc-radii", "1,3,5,10,20,50"]));
        assert_eq!(o.status.code(), Some(0));
    }
    let n: Vec<usize> = dirs.iter().map(|d| records(d).len()).collect();
    assert_eq!(n.iter().sum::<usize>(), 3, "shards {n:?}");
    let merged = base.join("merged");
    let mut c = sccloc();
    c.arg("merge").args(&dirs).arg("--out").arg(&merged);
    assert_eq!(run(c).status.code(), Some(0));
    let s = summary(&merged);
    assert_eq!(metrics(&s), metrics(&want));
    let names = |d: &Path| records(d).iter().map(|r| (r["name"].clone(), r["predicted"].clone())).collect::<Vec<_>>();
    assert_eq!(names(&merged), names(baseline()), "merged records in metadata order, same positions");
    // The same shard twice overlaps.
    let mut c = sccloc();
    c.arg("merge").arg(&dirs[0]).arg(&dirs[0]).arg("--out").arg(base.join("overlap"));
    let o = run(c);
    assert_eq!(o.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&base);
}
