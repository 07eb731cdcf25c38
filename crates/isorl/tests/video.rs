//! Videos of the greedy policy: `isorl eval --video` on fixed-seed CartPole and
//! Breakout-MinAtar runs writes one GIF frame per step of every evaluated episode, which
//! Pillow (an independent decoder, from the oracle venv) reads back frame by frame at the
//! stated size and rate; `log.video_every` writes `videos/step-N.gif` during training and
//! leaves the run's numbers as they are without it.

mod common;

use common::{metrics_without_timing, pillow_read, python_with, tiny_config, train_args};
use std::process::{Command, Output};

fn isorl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_isorl"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn eval_videos_have_a_frame_per_step_and_decode_with_pillow() {
    let py = python_with("PIL", "video test");
    let tmp = tempfile::tempdir().unwrap();
    // (env, frame size with the 18-pixel bar, frame duration at the env's rate)
    for (env, size, ms) in [
        ("CartPole-v1", (300, 218), 20),
        ("Breakout-MinAtar", (160, 178), 100),
    ] {
        let cfg = tiny_config(tmp.path(), env, "auto");
        let run = tmp.path().join(env);
        ok(&isorl(&train_args(&cfg, &run)));
        let gif = tmp.path().join(format!("{env}.gif"));
        // `isorl eval` of 3 episodes from seed 4, as JSON, with `extra` arguments.
        let eval = |extra: &[&str]| -> serde_json::Value {
            let mut args = vec![
                "eval",
                run.to_str().unwrap(),
                "--episodes",
                "3",
                "--seed",
                "4",
            ];
            args.extend(["--max-steps", "400", "--json"]);
            args.extend(extra);
            serde_json::from_str(&ok(&isorl(&args))).unwrap()
        };
        let json = eval(&["--video", gif.to_str().unwrap()]);
        let episode_frames: Vec<u64> = json["video"]["episode_frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        assert_eq!(episode_frames.len(), 3, "{json}");
        assert!(
            episode_frames.iter().all(|&n| (1..=400).contains(&n)),
            "{json}"
        );
        if env == "CartPole-v1" {
            // A reward of 1 a step: each episode's return is its length, its frame count.
            let returns: Vec<u64> = json["returns"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as u64)
                .collect();
            assert_eq!(returns, episode_frames, "{json}");
        }
        // The same returns as an evaluation without the video.
        let plain = eval(&[]);
        assert_eq!(plain["returns"], json["returns"], "{env}");
        let read = pillow_read(&py, &gif);
        assert_eq!(read["format"], "GIF");
        assert_eq!(
            read["frames"].as_u64().unwrap(),
            episode_frames.iter().sum::<u64>(),
            "{env}: {read}"
        );
        assert_eq!(json["video"]["frames"], read["frames"]);
        assert_eq!(read["size"], serde_json::json!([size.0, size.1]), "{env}");
        assert_eq!(
            read["sizes"],
            serde_json::json!([[size.0, size.1]]),
            "{env}"
        );
        assert_eq!(read["durations"], serde_json::json!([ms]), "{env}");
    }
    // Environments without a painter, and bad options, are refused before anything runs.
    let run = tmp.path().join("CartPole-v1");
    let out = isorl(&[
        "eval",
        run.to_str().unwrap(),
        "--video",
        tmp.path().join("x.gif").to_str().unwrap(),
        "--video-scale",
        "9",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("scale"));
    assert!(!tmp.path().join("x.gif").exists());
}

#[test]
fn training_videos_are_written_every_k_log_points_and_change_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), "Breakout-MinAtar", "auto");
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("[log]"), "{text}");
    let with = tmp.path().join("with.toml");
    std::fs::write(&with, text.replace("[log]\n", "[log]\nvideo_every = 2\n")).unwrap();
    let (plain, video) = (tmp.path().join("plain"), tmp.path().join("video"));
    ok(&isorl(&train_args(&cfg, &plain)));
    ok(&isorl(&train_args(&with, &video)));
    assert_eq!(
        metrics_without_timing(&plain),
        metrics_without_timing(&video)
    );
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(video.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut want: Vec<String> = rows
        .iter()
        .enumerate()
        .filter(|(i, _)| (i + 1) % 2 == 0)
        .map(|(_, r)| format!("step-{}.gif", r["step"].as_f64().unwrap() as u64))
        .collect();
    want.sort();
    let mut got: Vec<String> = std::fs::read_dir(video.join("videos"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    got.sort();
    assert!(!want.is_empty());
    assert_eq!(got, want);
    assert!(!plain.join("videos").exists());
}
