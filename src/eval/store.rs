//! The output folder of `sccloc eval`, written as the run goes so an interrupted run keeps what
//! it did: each query's results.csv row and results.jsonl record are appended (and the record
//! synced) when it finishes; run.json, written first, says what run made them (its
//! fingerprint); summary.json and trajectory.geojson are rewritten whole at the end from the
//! records on disk. `--resume` reads the records back and skips their queries; shards of one
//! run, each in its own folder, are merged back into one ([`merge`]).

use std::collections::{BTreeSet, HashMap};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::report::{csv_header, csv_row, jsonl_line, trajectory_geojson, ReportError};
use super::{summarize, EvalParams, QueryRecord, Summary};
use crate::util::fs::write_atomic;
use crate::util::rng::{fnv1a, FNV1A_BASIS};

/// One CSV row per query, appended as it finishes.
pub const RESULTS_CSV: &str = "results.csv";
/// One JSON record per query, appended and synced as it finishes: the run's source of truth.
pub const RESULTS_JSONL: &str = "results.jsonl";
/// The summary, rewritten at the end of every session (marked incomplete when interrupted).
pub const SUMMARY_JSON: &str = "summary.json";
/// What made the records: [`RunInfo`], written before the first query.
pub const RUN_JSON: &str = "run.json";
/// Predicted and true positions, rewritten with the summary.
pub const TRAJECTORY_GEOJSON: &str = "trajectory.geojson";
/// The files a run owns in its folder (what `--force` removes; other files are left alone).
pub const OUTPUT_FILES: [&str; 7] =
    [RESULTS_CSV, RESULTS_JSONL, SUMMARY_JSON, RUN_JSON, TRAJECTORY_GEOJSON, super::plots::ACC_CURVE_PNG, super::plots::ERROR_CDF_PNG];

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.to_path_buf(), source }
}

/// Everything that decides a run's per-query results (not which queries it runs: `--limit`
/// and `--shard` are left out, so a resumed run may ask for more and shards share one).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSpec {
    /// Dataset root (canonical path where it resolves).
    pub root: String,
    /// Region name.
    pub region: String,
    /// Split.
    pub split: String,
    /// The resolved `LocalizerConfig` (defaults, file, shorthands and `--set` applied), as JSON.
    pub config: serde_json::Value,
    /// The configuration file given, if any.
    pub config_file: Option<String>,
    /// The `--set KEY=VALUE` overrides, in order.
    pub overrides: Vec<String>,
    /// DINOv2 weights file, if any.
    pub weights: Option<String>,
    /// RoMa weights file, if any.
    pub roma_weights: Option<String>,
    /// Weights kept in f16 on the device.
    pub f16: bool,
    /// Half-width of the uniform prior offset per axis, metres.
    pub prior_offset_m: f64,
    /// Seed of the prior offset.
    pub prior_seed: u64,
    /// Uniform yaw noise, ± degrees.
    pub noise_yaw_deg: f64,
    /// Uniform pitch noise, ± degrees.
    pub noise_pitch_deg: f64,
    /// Uniform height noise, ± percent.
    pub noise_height_percent: f64,
    /// Seed of the telemetry noise.
    pub noise_seed: u64,
    /// Retrieval only (no matching, pose or selection).
    pub retrieval_only: bool,
}

impl RunSpec {
    /// A stable hash of the spec: [`fnv1a`] (64-bit) of its JSON (fields in declaration order, maps
    /// sorted by key), as 16 hex digits. The same spec gives the same fingerprint on every
    /// machine and build.
    pub fn fingerprint(&self) -> String {
        // serde_json's maps are BTreeMaps (no preserve_order feature): the text is canonical.
        let text = serde_json::to_string(self).unwrap_or_default();
        format!("{:016x}", fnv1a(FNV1A_BASIS, text.as_bytes()))
    }
}

/// A shard `I/N` of a run: the queries whose name hashes to `I − 1` modulo `N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    /// 1-based index, `1..=count`.
    pub index: usize,
    /// Number of shards, at least 1.
    pub count: usize,
}

/// `--shard` text that is not `I/N` with `1 <= I <= N`.
#[derive(Debug, Error)]
#[error("shard {text:?}: {reason} (expected I/N with 1 <= I <= N, e.g. 2/8)")]
pub struct ShardError {
    /// The text given.
    pub text: String,
    /// What is wrong with it.
    pub reason: &'static str,
}

impl std::str::FromStr for Shard {
    type Err = ShardError;
    fn from_str(s: &str) -> Result<Self, ShardError> {
        let err = |reason| ShardError { text: s.to_string(), reason };
        let (i, n) = s.split_once('/').ok_or_else(|| err("no `/`"))?;
        let index: usize = i.trim().parse().map_err(|_| err("the index is not a whole number"))?;
        let count: usize = n.trim().parse().map_err(|_| err("the count is not a whole number"))?;
        if count == 0 || index == 0 || index > count {
            return Err(err("the index is outside 1..=N"));
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// Whether query `name` belongs to this shard: [`fnv1a`] of the name modulo the count, so the
    /// split depends on the name alone, not on the metadata's order or the other queries.
    pub fn contains(&self, name: &str) -> bool {
        fnv1a(FNV1A_BASIS, name.as_bytes()) % self.count as u64 == (self.index - 1) as u64
    }
}

/// run.json: what produced a folder's records.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunInfo {
    /// [`RunSpec::fingerprint`] of `spec`; every record carries it too.
    pub fingerprint: String,
    /// What decides the results.
    pub spec: RunSpec,
    /// The shard this folder holds (`None`: all queries, or a merge of shards).
    pub shard: Option<Shard>,
    /// Reporting parameters (Acc@R radii) of the summary.
    pub params: EvalParams,
    /// scc-loc version (`CARGO_PKG_VERSION`).
    pub version: String,
    /// Git commit of the build, when known ([`crate::GIT_COMMIT`]).
    pub git_commit: Option<String>,
    /// When the run's first session started, RFC 3339 UTC.
    pub started: String,
}

impl RunInfo {
    /// The run of `spec`, started now by this build.
    pub fn new(spec: RunSpec, shard: Option<Shard>, params: EvalParams) -> Self {
        Self {
            fingerprint: spec.fingerprint(),
            spec,
            shard,
            params,
            version: crate::VERSION.to_string(),
            git_commit: crate::GIT_COMMIT.filter(|c| !c.is_empty()).map(String::from),
            started: crate::util::time::now_rfc3339_utc(),
        }
    }
}

/// How [`ResultsStore::open`] treats a folder that already holds files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpenMode {
    /// Refuse a non-empty folder.
    Fresh,
    /// Keep the records of the same run (same fingerprint and shard) and add to them; a folder
    /// without a run starts one.
    Resume,
    /// Remove the run's files ([`OUTPUT_FILES`]) and start over.
    Force,
}

fn shard_text(s: Option<Shard>) -> String {
    s.map_or("none".into(), |s| s.to_string())
}

/// Creates `dir` if needed, checks it is writable (a probe file written and removed) and, for
/// [`OpenMode::Fresh`], that it is empty. Run before any work, so a bad `--out` fails at once.
pub fn check_out_dir(dir: &Path, mode: OpenMode) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    if mode == OpenMode::Fresh {
        for e in std::fs::read_dir(dir).map_err(io(dir))? {
            let name = e.map_err(io(dir))?.file_name().to_string_lossy().into_owned();
            // The run's own lock (taken before this check) does not make the folder used.
            if name != crate::util::lock::LOCK_FILE {
                return Err(ReportError::NotEmpty { dir: dir.to_path_buf(), example: name });
            }
        }
    }
    let probe = dir.join(".sccloc-write-probe");
    write_atomic(&probe, b"")?;
    std::fs::remove_file(&probe).map_err(io(&probe))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ReportError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse { path: path.to_path_buf(), line: e.line(), message: e.to_string() })
}

/// Reads results.jsonl of `dir`: every record, each checked to carry `fingerprint`. A last line
/// without its newline is what a killed run was writing: it is ignored, and with `repair` cut
/// from the file so appends start on a fresh line.
fn read_records(dir: &Path, fingerprint: &str, repair: bool) -> Result<Vec<QueryRecord>, ReportError> {
    let path = dir.join(RESULTS_JSONL);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io(&path)(e)),
    };
    let whole = text.rfind('\n').map_or(0, |i| i + 1);
    if repair && whole < text.len() {
        let f = OpenOptions::new().write(true).open(&path).map_err(io(&path))?;
        f.set_len(whole as u64).map_err(io(&path))?;
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = Vec::new();
    for (i, line) in text[..whole].lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let parse = |message: String| ReportError::Parse { path: path.clone(), line: i + 1, message };
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| parse(e.to_string()))?;
        match v.get("fingerprint").and_then(|f| f.as_str()) {
            Some(f) if f == fingerprint => {}
            Some(f) => return Err(ReportError::Fingerprint { path: path.clone(), found: f.to_string(), expected: fingerprint.to_string() }),
            None => return Err(parse("the record has no `fingerprint`".into())),
        }
        let r: QueryRecord = serde_json::from_value(v).map_err(|e| parse(e.to_string()))?;
        if let Some(first) = seen.insert(r.name.clone(), i + 1) {
            return Err(ReportError::Duplicate {
                name: r.name,
                first: PathBuf::from(format!("{}:{first}", path.display())),
                second: PathBuf::from(format!("{}:{}", path.display(), i + 1)),
            });
        }
        out.push(r);
    }
    Ok(out)
}

/// A run's output folder, open for appending records.
pub struct ResultsStore {
    dir: PathBuf,
    run: RunInfo,
    csv: File,
    jsonl: File,
}

impl ResultsStore {
    /// Opens `dir` for the run `run` (see [`OpenMode`]) and returns the records already there
    /// (empty unless resuming). A resumed run keeps the first session's start time. results.csv
    /// is rewritten from results.jsonl, so the two agree wherever the last session stopped.
    pub fn open(dir: &Path, mode: OpenMode, mut run: RunInfo) -> Result<(Self, Vec<QueryRecord>), ReportError> {
        check_out_dir(dir, mode)?;
        let run_path = dir.join(RUN_JSON);
        if mode == OpenMode::Force {
            for f in OUTPUT_FILES {
                let p = dir.join(f);
                if p.exists() {
                    std::fs::remove_file(&p).map_err(io(&p))?;
                }
            }
        }
        let mut records = Vec::new();
        if mode == OpenMode::Resume {
            if run_path.exists() {
                let old: RunInfo = read_json(&run_path)?;
                if old.fingerprint != run.fingerprint {
                    return Err(ReportError::Fingerprint { path: run_path, found: old.fingerprint, expected: run.fingerprint });
                }
                if old.shard != run.shard {
                    return Err(ReportError::ShardMismatch { dir: dir.to_path_buf(), found: shard_text(old.shard), expected: shard_text(run.shard) });
                }
                run.started = old.started;
                records = read_records(dir, &run.fingerprint, true)?;
            } else if dir.join(RESULTS_JSONL).exists() {
                return Err(ReportError::MissingRun { dir: dir.to_path_buf() });
            }
        }
        let text = serde_json::to_string_pretty(&run).map_err(|e| ReportError::Serialize { what: "run.json", message: e.to_string() })?;
        write_atomic(&run_path, text.as_bytes())?;
        let mut csv = csv_header();
        csv.push('\n');
        for r in &records {
            csv.push_str(&csv_row(r));
            csv.push('\n');
        }
        let csv_path = dir.join(RESULTS_CSV);
        write_atomic(&csv_path, csv.as_bytes())?;
        let append = |p: &Path| OpenOptions::new().create(true).append(true).open(p).map_err(io(p));
        let csv = append(&csv_path)?;
        let jsonl = append(&dir.join(RESULTS_JSONL))?;
        Ok((Self { dir: dir.to_path_buf(), run, csv, jsonl }, records))
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The run.
    pub fn run(&self) -> &RunInfo {
        &self.run
    }

    /// Appends one query's CSV row and JSONL record. The record is synced to disk before this
    /// returns: once a query is reported done, a kill does not lose it.
    pub fn append(&mut self, r: &QueryRecord) -> Result<(), ReportError> {
        let csv_path = self.dir.join(RESULTS_CSV);
        // One write per line: with O_APPEND the line lands whole or (killed) as a tail fragment.
        self.csv.write_all(format!("{}\n", csv_row(r)).as_bytes()).map_err(io(&csv_path))?;
        let path = self.dir.join(RESULTS_JSONL);
        let line = jsonl_line(r, &self.run.fingerprint)?;
        self.jsonl.write_all(format!("{line}\n").as_bytes()).map_err(io(&path))?;
        self.jsonl.sync_data().map_err(io(&path))
    }

    /// Appends many records (a merge), synced once at the end.
    pub fn append_all(&mut self, records: &[QueryRecord]) -> Result<(), ReportError> {
        let (mut csv, mut jsonl) = (String::new(), String::new());
        for r in records {
            csv.push_str(&csv_row(r));
            csv.push('\n');
            jsonl.push_str(&jsonl_line(r, &self.run.fingerprint)?);
            jsonl.push('\n');
        }
        let csv_path = self.dir.join(RESULTS_CSV);
        self.csv.write_all(csv.as_bytes()).map_err(io(&csv_path))?;
        let path = self.dir.join(RESULTS_JSONL);
        self.jsonl.write_all(jsonl.as_bytes()).map_err(io(&path))?;
        self.jsonl.sync_data().map_err(io(&path))
    }

    /// Reads the records back from disk, summarizes them (`n_expected` queries asked for;
    /// `complete` false marks an interrupted run whatever the counts), and writes summary.json
    /// and trajectory.geojson whole.
    pub fn finish(&self, n_expected: usize, complete: bool, adapter: &str) -> Result<(Summary, Vec<QueryRecord>), ReportError> {
        let records = read_records(&self.dir, &self.run.fingerprint, false)?;
        let mut s = summarize(&records, n_expected, &self.run.params);
        s.complete &= complete;
        s.adapter = adapter.to_string();
        s.run = Some(self.run.clone());
        s.finished = Some(crate::util::time::now_rfc3339_utc());
        write_summary(&self.dir, &s, &records)?;
        Ok((s, records))
    }
}

/// Writes summary.json, trajectory.geojson and the plots ([`super::plots`]) into `dir`, each
/// whole (temporary + rename).
pub fn write_summary(dir: &Path, summary: &Summary, records: &[QueryRecord]) -> Result<(), ReportError> {
    let s = serde_json::to_string_pretty(summary).map_err(|e| ReportError::Serialize { what: "summary", message: e.to_string() })?;
    write_atomic(&dir.join(SUMMARY_JSON), s.as_bytes())?;
    write_atomic(&dir.join(TRAJECTORY_GEOJSON), trajectory_geojson(records).to_string().as_bytes())?;
    let params = summary.run.as_ref().map(|r| r.params.clone()).unwrap_or_default();
    super::plots::write_plots(dir, records, &params)?;
    Ok(())
}

/// A finished (or interrupted) run's folder, read back.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// run.json.
    pub run: RunInfo,
    /// The records, in file order.
    pub records: Vec<QueryRecord>,
    /// summary.json, if the run got to write one.
    pub summary: Option<Summary>,
}

/// Reads run.json, results.jsonl (every record checked against the run's fingerprint) and, if
/// present, summary.json of `dir`.
pub fn read_output(dir: &Path) -> Result<RunOutput, ReportError> {
    let run_path = dir.join(RUN_JSON);
    if !run_path.is_file() {
        return Err(ReportError::MissingRun { dir: dir.to_path_buf() });
    }
    let run: RunInfo = read_json(&run_path)?;
    let records = read_records(dir, &run.fingerprint, false)?;
    let sp = dir.join(SUMMARY_JSON);
    let summary = if sp.is_file() { Some(read_json(&sp)?) } else { None };
    Ok(RunOutput { run, records, summary })
}

/// Shards merged into one run's records.
#[derive(Clone, Debug)]
pub struct Merged {
    /// The run (the first shard's, without a shard, started at the earliest shard's start).
    pub run: RunInfo,
    /// Every shard's records, in metadata order (as one run writes them).
    pub records: Vec<QueryRecord>,
    /// Queries the shards asked for, together.
    pub n_expected: usize,
    /// Whether every shard is complete and the shards are all `1/N ..= N/N` of one split.
    pub complete: bool,
    /// The adapters the shards ran on, distinct, in shard order.
    pub adapters: Vec<String>,
    /// Why the merge is incomplete, when it is.
    pub missing: Vec<String>,
}

/// Reads the shard folders `dirs` and merges their records. Refuses shards of different runs
/// (fingerprints), a query recorded in two shards, and a shard that never wrote its summary
/// (killed: finish it with `--resume` first).
pub fn merge(dirs: &[PathBuf]) -> Result<Merged, ReportError> {
    let mut first: Option<(PathBuf, RunInfo)> = None;
    let mut owner: HashMap<String, PathBuf> = HashMap::new();
    let mut records = Vec::new();
    let (mut n_expected, mut complete, mut adapters, mut missing) = (0, true, Vec::<String>::new(), Vec::new());
    let mut shards: Vec<Option<Shard>> = Vec::new();
    for dir in dirs {
        let out = read_output(dir)?;
        let Some(summary) = out.summary else {
            return Err(ReportError::Merge {
                dir: dir.clone(),
                message: "it has no summary.json (the run was killed): finish it with `sccloc eval --resume` first".into(),
            });
        };
        match &first {
            None => first = Some((dir.clone(), out.run.clone())),
            Some((_, run)) if run.fingerprint != out.run.fingerprint => {
                return Err(ReportError::Fingerprint { path: dir.join(RUN_JSON), found: out.run.fingerprint, expected: run.fingerprint.clone() })
            }
            Some(_) => {}
        }
        for r in out.records {
            if let Some(other) = owner.insert(r.name.clone(), dir.clone()) {
                return Err(ReportError::Duplicate { name: r.name, first: other, second: dir.clone() });
            }
            records.push(r);
        }
        n_expected += summary.n_expected;
        if !summary.complete {
            complete = false;
            missing.push(format!("{} is incomplete ({} of {} queries)", dir.display(), summary.n_queries, summary.n_expected));
        }
        for a in summary.adapter.split(", ").filter(|a| !a.is_empty()) {
            if !adapters.iter().any(|x| x == a) {
                adapters.push(a.to_string());
            }
        }
        shards.push(out.run.shard);
    }
    let Some((_, mut run)) = first else {
        return Err(ReportError::Merge { dir: PathBuf::new(), message: "no shard folders given".into() });
    };
    // Shards of one split cover 1..=N exactly once (a repeated shard overlaps and failed above).
    if let Some(Some(s0)) = shards.first() {
        let counts: BTreeSet<usize> = shards.iter().map(|s| s.map_or(0, |s| s.count)).collect();
        if counts.len() > 1 {
            return Err(ReportError::Merge {
                dir: dirs[0].clone(),
                message: format!("the folders hold shards of different splits: {:?}", shards.iter().map(|&s| shard_text(s)).collect::<Vec<_>>()),
            });
        }
        let have: BTreeSet<usize> = shards.iter().flatten().map(|s| s.index).collect();
        let lacking: Vec<String> = (1..=s0.count).filter(|i| !have.contains(i)).map(|i| format!("{i}/{}", s0.count)).collect();
        if !lacking.is_empty() {
            complete = false;
            missing.push(format!("shards {} are not among the folders", lacking.join(", ")));
        }
    }
    records.sort_by(|a, b| a.index.cmp(&b.index).then_with(|| a.name.cmp(&b.name)));
    run.shard = None;
    // The earliest start: RFC 3339 UTC strings of one format sort as times.
    run.started = dirs.iter().filter_map(|d| read_json::<RunInfo>(&d.join(RUN_JSON)).ok()).map(|r| r.started).min().unwrap_or(run.started);
    Ok(Merged { run, records, n_expected, complete, adapters, missing })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoPoint;

    fn spec() -> RunSpec {
        RunSpec {
            root: "/data".into(),
            region: "demo".into(),
            split: "test".into(),
            config: serde_json::json!({"retrieval": {"top_n": 5}}),
            config_file: None,
            overrides: vec![],
            weights: None,
            roma_weights: None,
            f16: false,
            prior_offset_m: 120.0,
            prior_seed: 1,
            noise_yaw_deg: 0.0,
            noise_pitch_deg: 0.0,
            noise_height_percent: 0.0,
            noise_seed: 7,
            retrieval_only: false,
        }
    }

    fn rec(name: &str, index: usize, err: f64) -> QueryRecord {
        let p = GeoPoint { e: 1.0, n: 2.0, lat: 0.0, lon: 0.0, alt: 0.0, map: None };
        QueryRecord { name: name.into(), index: Some(index), truth: Some(p), predicted: Some(p), error_m: Some(err), ..Default::default() }
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sccloc_store_{tag}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn fingerprint_is_stable_and_sees_every_field() {
        let a = spec();
        // Pinned (util::rng::fnv1a of the compact JSON, computed independently): a change here means every
        // stored run's fingerprint changed and their resumes and merges would be refused.
        assert_eq!(a.fingerprint(), "4775f0d78b227499");
        let mut b = a.clone();
        b.noise_seed = 8;
        assert_ne!(a.fingerprint(), b.fingerprint());
        let mut c = a.clone();
        c.config["retrieval"]["top_n"] = serde_json::json!(6);
        assert_ne!(a.fingerprint(), c.fingerprint());
        let mut d = a.clone();
        d.overrides.push("sgva.alpha=0.3".into());
        assert_ne!(a.fingerprint(), d.fingerprint());
    }

    #[test]
    fn shards_split_by_name_and_cover_every_query_once() {
        assert!("0/3".parse::<Shard>().is_err() && "4/3".parse::<Shard>().is_err() && "1-3".parse::<Shard>().is_err());
        let s: Vec<Shard> = (1..=3).map(|i| format!("{i}/3").parse().unwrap()).collect();
        let names: Vec<String> = (0..200).map(|i| format!("./Data/q/{i:04}.JPG")).collect();
        let mut sizes = [0usize; 3];
        for n in &names {
            let owners: Vec<usize> = (0..3).filter(|&k| s[k].contains(n)).collect();
            assert_eq!(owners.len(), 1, "{n}");
            sizes[owners[0]] += 1;
        }
        assert!(sizes.iter().all(|&k| k > 40), "unbalanced split {sizes:?}");
    }

    #[test]
    fn resume_keeps_records_and_refuses_another_run() {
        let dir = tmp("resume");
        let run = RunInfo::new(spec(), None, EvalParams::default());
        let (mut st, done) = ResultsStore::open(&dir, OpenMode::Fresh, run.clone()).unwrap();
        assert!(done.is_empty());
        st.append(&rec("a", 0, 1.0)).unwrap();
        drop(st);
        // A killed writer's half line is dropped on resume.
        let mut f = OpenOptions::new().append(true).open(dir.join(RESULTS_JSONL)).unwrap();
        f.write_all(b"{\"name\":\"b\",\"trun").unwrap();
        drop(f);
        assert!(matches!(ResultsStore::open(&dir, OpenMode::Fresh, run.clone()), Err(ReportError::NotEmpty { .. })));
        let (mut st, done) = ResultsStore::open(&dir, OpenMode::Resume, run.clone()).unwrap();
        assert_eq!(done.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["a"]);
        st.append(&rec("b", 1, 3.0)).unwrap();
        let (s, recs) = st.finish(3, true, "test").unwrap();
        assert_eq!((s.n_queries, s.n_expected, s.complete), (2, 3, false));
        assert_eq!(recs.len(), 2);
        assert_eq!(std::fs::read_to_string(dir.join(RESULTS_CSV)).unwrap().lines().count(), 3);
        // Another configuration is refused, naming both fingerprints.
        let mut other = spec();
        other.prior_seed = 2;
        let e = ResultsStore::open(&dir, OpenMode::Resume, RunInfo::new(other.clone(), None, EvalParams::default())).err().unwrap();
        assert!(e.to_string().contains(&run.fingerprint) && e.to_string().contains(&other.fingerprint()), "{e}");
        // --force starts over.
        let (_, done) = ResultsStore::open(&dir, OpenMode::Force, RunInfo::new(other, None, EvalParams::default())).unwrap();
        assert!(done.is_empty());
        assert_eq!(std::fs::read_to_string(dir.join(RESULTS_JSONL)).unwrap(), "");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn merge_refuses_overlaps_and_other_runs() {
        let base = tmp("merge");
        let mk = |name: &str, shard: &str, recs: &[QueryRecord], s: RunSpec| {
            let dir = base.join(name);
            let (mut st, _) = ResultsStore::open(&dir, OpenMode::Fresh, RunInfo::new(s, Some(shard.parse().unwrap()), EvalParams::default())).unwrap();
            for r in recs {
                st.append(r).unwrap();
            }
            st.finish(recs.len(), true, "gpu").unwrap();
            dir
        };
        let a = mk("a", "1/2", &[rec("q2", 2, 4.0), rec("q0", 0, 1.0)], spec());
        let b = mk("b", "2/2", &[rec("q1", 1, 2.0)], spec());
        let m = merge(&[a.clone(), b.clone()]).unwrap();
        assert!(m.complete, "{:?}", m.missing);
        assert_eq!(m.records.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["q0", "q1", "q2"]);
        assert_eq!((m.n_expected, m.adapters.clone()), (3, vec!["gpu".to_string()]));
        let m = merge(std::slice::from_ref(&a)).unwrap();
        assert!(!m.complete && m.missing[0].contains("2/2"), "{:?}", m.missing);
        let c = mk("c", "2/2", &[rec("q0", 0, 1.0)], spec());
        assert!(matches!(merge(&[a.clone(), c]), Err(ReportError::Duplicate { .. })));
        let mut other = spec();
        other.region = "x".into();
        let d = mk("d", "2/2", &[rec("q1", 1, 2.0)], other);
        assert!(matches!(merge(&[a, d]), Err(ReportError::Fingerprint { .. })));
        let _ = std::fs::remove_dir_all(&base);
    }
}
