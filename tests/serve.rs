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

#[test]
fn stdio_server_answers_bad_requests_by_field_and_keeps_serving() {
    let root = demo();
    let text = std::fs::read_to_string(root.join("Data/metadata/test_Thermal.json")).unwrap();
    let m = QueryMeta::from_json(&serde_json::from_str::<Value>(&text).unwrap()[0], 0).unwrap();
    let region = Region::load(&root, "demo").unwrap();
    let (te, tn) = wgs84_to_utm(m.lat, m.lon, region.zone);
    let image = root.join(m.name.trim_start_matches("./"));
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
