//! `run.mcap`: read back with the `mcap` crate, channels and schemas as documented, one message
//! per topic and step, and the decoded values equal to summary.json's.

use std::collections::BTreeMap;
use std::process::Command;

#[test]
fn run_mcap_has_the_documented_topics_and_matches_the_summary() {
    let dir = std::env::temp_dir().join(format!("leuko-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = dir.join("scene.toml");
    std::fs::write(
        &scene,
        "name = 'mcap'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 3\n\
         [time]\nduration_s = 0.01\ndt_max_s = 0.002\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 9.0]\nshear_modulus_pa = 5.0\n\
         [[cells]]\nradius_um = 4.0\ncenter_um = [0.0, 20.0, 12.0]\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_leuko"))
        .args([
            "run",
            scene.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let steps = summary["steps"].as_u64().unwrap() as usize;
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut cells = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        let expect = match m.channel.topic.as_str() {
            "/scene" => "foxglove.SceneUpdate",
            "/tf" => "foxglove.FrameTransform",
            "/log" => "foxglove.Log",
            "/cells" => "leuko.CellStates",
            "/solver" => "leuko.SolverStats",
            t => panic!("unexpected topic {t}"),
        };
        assert_eq!(schema.name, expect);
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON message");
        if m.channel.topic == "/scene" {
            let ents = v["entities"].as_array().unwrap();
            assert_eq!(ents.len(), 3, "wall + 2 cells");
            assert!(
                ents[1]["triangles"][0]["indices"].as_array().unwrap().len() == 3 * 8 * 6 * 9,
                "elastic cell as triangles"
            );
            assert!(
                ents[2]["spheres"].as_array().unwrap().len() == 1,
                "rigid cell as a sphere"
            );
        }
        if m.channel.topic == "/cells" {
            assert_eq!(
                m.log_time,
                (v["time_s"].as_f64().unwrap() * 1e9).round() as u64,
                "log time is simulated time"
            );
            cells.push(v);
        }
    }
    for t in ["/scene", "/tf", "/cells", "/solver"] {
        assert_eq!(
            counts[t],
            steps + 1,
            "{t}: one message per step and the initial state"
        );
    }
    // Start and end messages, and the run's tracing events at info and above (TracingLayer).
    assert!(counts["/log"] >= 3, "/log has {} messages", counts["/log"]);
    let logs: Vec<String> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/log")
        .map(|m| String::from_utf8_lossy(&m.data).into_owned())
        .collect();
    assert!(
        logs.iter()
            .any(|l| l.contains("run started") && l.contains("leuko::cli")),
        "{logs:?}"
    );
    // Decoded values equal the summary's (which keeps every step of this short run).
    for (k, v) in cells.iter().enumerate() {
        for c in 0..2 {
            let p = &v["cells"][c]["position_um"];
            let s = &summary["cells"][c]["series"]["position_um"][k];
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                assert_eq!(p[axis].as_f64(), s[i].as_f64(), "step {k} cell {c} {axis}");
            }
            assert_eq!(
                v["cells"][c]["aspect_ratio"].as_f64(),
                summary["cells"][c]["series"]["aspect_ratio"][k].as_f64()
            );
        }
    }
    // The scene is attached and in the metadata.
    let summary_rec = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    assert_eq!(summary_rec.attachment_indexes.len(), 1);
    assert_eq!(summary_rec.metadata_indexes.len(), 1);
}
