//! `sccloc serve --stdio` driven by a client over its stdin/stdout: bad requests are answered
//! with the field at fault and the server keeps serving; a good one is localized.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};

use scc_loc::geo::query::QueryMeta;
use scc_loc::geo::region::Region;
use scc_loc::geo::utm::wgs84_to_utm;
use serde_json::{json, Value};

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

/// The demo scene's root, its first query's metadata, its frame and its true position (UTM
/// metres).
fn first_query() -> (std::path::PathBuf, QueryMeta, std::path::PathBuf, (f64, f64)) {
    let root = demo();
    let text = std::fs::read_to_string(root.join("Data/metadata/test_Thermal.json")).unwrap();
    let m = QueryMeta::from_json(&serde_json::from_str::<Value>(&text).unwrap()[0], 0).unwrap();
    let region = Region::load(&root, "demo").unwrap();
    let truth = wgs84_to_utm(m.lat, m.lon, region.crs.utm_zone().unwrap());
    let image = root.join(m.name.trim_start_matches("./"));
    (root, m, image, truth)
}

#[test]
fn stdio_server_answers_bad_requests_by_field_and_keeps_serving() {
    let (root, m, image, (te, tn)) = first_query();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["serve", "--stdio", "--root", root.to_str().unwrap(), "--region", "demo"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    // A JSON string is sent as its raw text (to send lines that are not JSON).
    let mut ask = |req: Value| -> Value {
        match &req {
            Value::String(raw) => writeln!(stdin, "{raw}").unwrap(),
            _ => writeln!(stdin, "{req}").unwrap(),
        }
        stdin.flush().unwrap();
        serde_json::from_str(&lines.next().expect("the server answers").unwrap()).unwrap()
    };
    let telemetry = json!({
        "yaw_deg": m.yaw, "pitch_deg": m.pitch, "rel_height_m": m.rel_height,
        "focal_mm": m.focal_len, "sensor_diagonal_mm": m.cam_size,
        "prior": {"utm": {"e": te - 50.0, "n": tn + 30.0}},
    });
    // A misspelt telemetry key, a missing field, a setting out of range, a missing image.
    let a = ask(json!({"id": 1, "image": image, "telemetry": {"yaw": 3.0}}));
    assert_eq!((a["id"].clone(), a["field"].as_str()), (json!(1), Some("yaw")), "{a}");
    let mut t = telemetry.clone();
    t.as_object_mut().unwrap().remove("pitch_deg");
    let a = ask(json!({"id": "b", "image": image, "telemetry": t}));
    assert_eq!(a["field"].as_str(), Some("telemetry.pitch"), "{a}");
    assert!(a["error"].as_str().unwrap().contains("missing"), "{a}");
    let a = ask(json!({"id": 3, "image": image, "telemetry": telemetry, "set": ["retrieval.top_n=0"]}));
    assert_eq!(a["field"].as_str(), Some("retrieval.top_n"), "{a}");
    let a = ask(json!({"id": 4, "image": "/nonexistent/frame.jpg", "telemetry": telemetry}));
    assert_eq!(a["field"].as_str(), Some("image"), "{a}");
    let a = ask(json!(42));
    assert!(a["error"].as_str().is_some_and(|e| e.contains("expected")), "{a}");
    let a = ask(Value::String("this is not JSON".into()));
    assert!(a["error"].is_string() && a["id"].is_null(), "{a}");
    // Still serving: a good request is localized, as an eval record.
    let a = ask(json!({"id": 6, "image": image, "name": "frame-1", "telemetry": telemetry}));
    assert_eq!((a["id"].clone(), a["name"].as_str()), (json!(6), Some("frame-1")), "{a}");
    assert!(a["error"].is_null(), "{a}");
    let (e, n) = (a["predicted"]["e"].as_f64().unwrap(), a["predicted"]["n"].as_f64().unwrap());
    assert!((e - te).hypot(n - tn) < 5.0, "({e}, {n}) vs ({te}, {tn})");
    assert!(a["candidates"].as_array().is_some_and(|c| !c.is_empty()) && a["telemetry"]["rel_height_m"].is_number(), "{a}");
    drop(stdin);
    assert!(child.wait().unwrap().success(), "the server ends when its input does");
}

/// One HTTP/1.1 exchange over a fresh connection: the status, the headers (lower-cased names)
/// and the body.
fn http(addr: &str, method: &str, path: &str, body: &str) -> (u16, Vec<(String, String)>, String) {
    use std::io::Read;
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).unwrap();
    let (head, body) = raw.split_once("\r\n\r\n").unwrap();
    let mut lines = head.lines();
    let status = lines.next().unwrap().split_whitespace().nth(1).unwrap().parse().unwrap();
    let headers = lines.filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string())).collect();
    (status, headers, body.to_string())
}

#[test]
fn http_server_localizes_queues_and_reports() {
    let (root, m, image, (te, tn)) = first_query();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["serve", "--listen", "127.0.0.1:0", "--queue", "1", "--root", root.to_str().unwrap(), "--region", "demo"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap()).lines();
    let addr = loop {
        let line = stderr.next().expect("the server says where it listens").unwrap();
        if let Some(rest) = line.split("listening on ").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    let health = |addr: &str| -> Value { serde_json::from_str(&http(addr, "GET", "/v1/health", "").2).unwrap() };
    assert_eq!(health(&addr)["status"], "ok");
    let good = json!({"id": "g", "image": image, "telemetry": {
        "yaw_deg": m.yaw, "pitch_deg": m.pitch, "rel_height_m": m.rel_height, "focal_mm": m.focal_len,
        "sensor_diagonal_mm": m.cam_size, "prior": {"utm": {"e": te + 40.0, "n": tn - 20.0}}}})
    .to_string();
    // One localization running, one request waiting: the next is turned away with Retry-After.
    let first = {
        let (addr, good) = (addr.clone(), good.clone());
        std::thread::spawn(move || http(&addr, "POST", "/v1/localize", &good))
    };
    let wait_for = |key: &str, n: u64| {
        let t = std::time::Instant::now();
        while health(&addr)[key].as_u64() != Some(n) {
            assert!(t.elapsed().as_secs() < 60, "{key} never reached {n}: {}", health(&addr));
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    };
    wait_for("running", 1);
    let second = {
        let addr = addr.clone();
        std::thread::spawn(move || http(&addr, "POST", "/v1/localize", r#"{"id": 2, "image": "x.jpg", "telemetry": {"yaw": 1}}"#))
    };
    wait_for("queue_waiting", 1);
    let (status, headers, body) = http(&addr, "POST", "/v1/localize", &good);
    assert_eq!(status, 503, "{body}");
    assert!(headers.iter().any(|(k, v)| k == "retry-after" && v.parse::<u32>().is_ok()), "{headers:?}");
    let (status, _, body) = first.join().unwrap();
    assert_eq!(status, 200, "{body}");
    let a: Value = serde_json::from_str(&body).unwrap();
    let (e, n) = (a["predicted"]["e"].as_f64().unwrap(), a["predicted"]["n"].as_f64().unwrap());
    assert!((e - te).hypot(n - tn) < 5.0 && a["id"] == "g", "{a}");
    let (status, _, body) = second.join().unwrap();
    assert_eq!(status, 400, "{body}");
    assert_eq!(serde_json::from_str::<Value>(&body).unwrap()["field"], "yaw");
    let (status, headers, text) = http(&addr, "GET", "/metrics", "");
    assert!(status == 200 && headers.iter().any(|(k, v)| k == "content-type" && v.starts_with("text/plain")), "{headers:?}");
    for line in [
        "sccloc_requests_total{outcome=\"localized\"} 1",
        "sccloc_requests_total{outcome=\"bad_request\"} 1",
        "sccloc_requests_total{outcome=\"rejected\"} 1",
        "sccloc_worker_seconds_count 2",
    ] {
        assert!(text.lines().any(|l| l == line), "{line} not in\n{text}");
    }
    child.kill().unwrap();
    child.wait().unwrap();
}
