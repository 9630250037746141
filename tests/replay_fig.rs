//! `cascade reproduce fig5.2` end to end at 1/1000 of the thesis' scale: 5,000 insertions into
//! buffers of 1,000 (Fig 5.2: ages of stored experiences in FIFO, reservoir and MTR buffers).

use std::fs;
use std::process::Command;

#[test]
fn reproduce_fig5_2_at_small_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(["reproduce", "fig5.2", "--scale", "0.001", "--out"])
        .arg(tmp.path())
        .arg("-q")
        .output()
        .expect("cascade runs");
    assert!(
        out.status.success(),
        "cascade reproduce fig5.2 failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let root = tmp.path().join("fig5_2_replay_ages");
    for f in ["config.toml", "summary.json", "fig5_2.png", "fig5_2.svg"] {
        let p = root.join(f);
        assert!(
            p.exists() && fs::metadata(&p).unwrap().len() > 0,
            "missing {f}"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["figure"], "fig5.2");
    assert_eq!(summary["scale"], 0.001);
    let r = &summary["replay_ages"];
    assert_eq!(r["insertions"], 5_000);
    assert_eq!(r["capacity"], 1_000);
    let buffers = r["buffers"].as_array().unwrap();
    let names: Vec<&str> = buffers
        .iter()
        .map(|b| b["buffer"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["fifo", "reservoir", "mtr_cascade"]);
    // FIFO and reservoir are full; the MTR cascade holds what the overflow does not.
    assert_eq!(buffers[0]["stored"][0], 1_000);
    assert_eq!(buffers[0]["max_age"][0], 1_000);
    assert_eq!(buffers[1]["stored"][0], 1_000);
    let occupancy: Vec<u64> = r["mtr_occupancy"][0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(occupancy.len(), 21);
    assert_eq!(occupancy.iter().sum::<u64>(), 1_000);
    assert_eq!(
        buffers[2]["stored"][0].as_u64().unwrap(),
        occupancy[..20].iter().sum::<u64>()
    );
    // The figure states its reduced scale.
    let svg = fs::read_to_string(root.join("fig5_2.svg")).unwrap();
    assert!(svg.contains("reduced scale"));
    assert!(svg.contains("Fig 5.2"));
}
