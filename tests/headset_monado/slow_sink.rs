//! Issue 26: the headset's frame loop never waits on the control loop's
//! slow work. On the fake YARP head, its trace goes to a pipe that the test
//! drains at 2 kB/s (a slow disk, a stalled log collector) and the head
//! and its left camera stop answering for 3 s (SIGSTOP): the display frames come as they do
//! with a plain file and a live head, and the control ticks stay evenly
//! spread, never run in bursts. Before the control session had a thread of
//! its own, a run with such a pipe made 96 of its 300 frames in 90 s.

use super::*;

use std::io::Read;

/// Frame intervals (s) from the frame log.
fn intervals(run: &Run) -> Vec<f64> {
    run.frames
        .iter()
        .filter_map(|f| f["frame_interval_s"].as_f64())
        .collect()
}

/// The shortest time spanned by three ticks in a row: about two control
/// periods when the ticks are evenly spread, near zero in a burst.
fn shortest_three_ticks_s(t_s: &[f64]) -> f64 {
    t_s.windows(3)
        .map(|w| w[2] - w[0])
        .fold(f64::INFINITY, f64::min)
}

/// The fake head and its left camera stop for 3 s (SIGSTOP, then
/// SIGCONT), from a thread of its own: the run goes on meanwhile.
fn stall_the_head() {
    let run_dir = std::env::var("GAZEXR_YARP_RUN").unwrap_or_else(|_| "/tmp/gazexr-yarp".into());
    let pids: Vec<String> = ["head.pid", "cam-left.pid"]
        .iter()
        .map(|f| {
            let pid = std::fs::read_to_string(Path::new(&run_dir).join(f)).expect("a pid file");
            pid.trim().to_owned()
        })
        .collect();
    fn signal(sig: &str, pids: &[String]) {
        for pid in pids {
            let sent = Command::new("kill")
                .args([sig, pid])
                .status()
                .expect("kill");
            assert!(sent.success(), "kill {sig} {pid}");
        }
    }
    signal("-STOP", &pids);
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(3));
        signal("-CONT", &pids);
    });
}

fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn a_trace_on_a_slow_pipe_costs_the_headset_no_frames_and_no_tick_bursts() {
    let _turn = MONADO.lock().unwrap_or_else(|e| e.into_inner());
    let Some((dir, config, scenario)) = prepare_yarp("headset-slow-trace") else {
        return;
    };
    let dir = dir.path();
    const WANTED: u64 = 300;
    const STALL_AT_FRAME: usize = 10;
    let config_arg = config.display().to_string();
    let on_yarp = ["--config", config_arg.as_str(), "--robot", "yarp"];

    // The baseline: the trace to a plain file, on the simulated head (the
    // display's frames are what is compared).
    let t0 = Instant::now();
    let plain = run_headset(dir, &scenario, WANTED, &[], None);
    let plain_s = t0.elapsed().as_secs_f64();
    assert!(plain.status.success(), "baseline: {}", plain.stderr);

    // The same run with the trace on a pipe drained at 2 kB/s; its frame
    // log starts empty (the stall waits for its own frame). The pipe takes
    // only the trace's first second or so (its 64 kB buffer, then 2 kB/s),
    // so the stall starts early, to fall within the ticks it takes.
    std::fs::remove_file(dir.join("frames.jsonl")).expect("the baseline's frame log");
    let pipe = dir.join("slow-trace.pipe");
    let made = Command::new("mkfifo").arg(&pipe).status().expect("mkfifo");
    assert!(made.success(), "mkfifo {}", pipe.display());
    let drain_path = pipe.clone();
    let drained = std::thread::spawn(move || {
        let mut f = std::fs::File::open(&drain_path).expect("open the pipe");
        let mut got = Vec::new();
        let mut buf = [0u8; 200];
        loop {
            match f.read(&mut buf) {
                Ok(0) | Err(_) => return got,
                Ok(n) => got.extend_from_slice(&buf[..n]),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    let pipe_arg = pipe.display().to_string();
    let t0 = Instant::now();
    let mut args = on_yarp.to_vec();
    args.extend(["--trace", pipe_arg.as_str()]);
    let slow = run_headset(
        dir,
        &scenario,
        WANTED,
        &args,
        Some((STALL_AT_FRAME, Interrupt::Probe(Box::new(stall_the_head)))),
    );
    let slow_s = t0.elapsed().as_secs_f64();
    let drained = drained.join().unwrap_or_default();
    let drained_bytes = drained.len();
    assert!(slow.status.success(), "slow pipe: {}", slow.stderr);
    // The lines the pipe took are the trace's first, whole and in order.
    let slow_ticks: Vec<f64> = String::from_utf8_lossy(&drained)
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|v| v["t_s"].as_f64())
        .collect();
    let plain_ticks: Vec<f64> = plain.trace.iter().map(|r| r.t_s).collect();

    let (plain_dt, slow_dt) = (intervals(&plain), intervals(&slow));
    let figures = |dt: &[f64], ticks: &[f64]| {
        format!(
            "{} frames, interval median {:.1} ms, p99 {:.1} ms, max {:.1} ms; {} ticks read, \
             three in a row span at least {:.1} ms",
            dt.len() + 1,
            quantile(dt, 0.5) * 1e3,
            quantile(dt, 0.99) * 1e3,
            quantile(dt, 1.0) * 1e3,
            ticks.len(),
            shortest_three_ticks_s(ticks) * 1e3,
        )
    };
    eprintln!(
        "plain file ({plain_s:.1} s): {}\nslow pipe ({slow_s:.1} s, {drained_bytes} bytes drained): {}",
        figures(&plain_dt, &plain_ticks),
        figures(&slow_dt, &slow_ticks)
    );
    assert!(
        slow.frames.len() as u64 >= WANTED && slow.frames.len() == plain.frames.len(),
        "every frame made: {} (baseline {})",
        slow.frames.len(),
        plain.frames.len()
    );
    // The pipe took a few kB of the megabytes the ticks wrote: it was slow.
    assert!(drained_bytes < 200_000, "{drained_bytes} bytes drained");
    // The stall reached the display: the left camera's shown frame grew
    // old (its stream stopped), while the frames kept coming.
    let oldest_left_s = slow
        .frames
        .iter()
        .filter_map(|f| f["camera_age_s"]["left"].as_f64())
        .fold(0.0, f64::max);
    eprintln!(
        "stalled 3 s: the left camera's shown frame up to {oldest_left_s:.2} s old; link down \
         said: {}",
        slow.stderr.contains("link down")
    );
    assert!(
        oldest_left_s > 2.0,
        "the stall did not show: {oldest_left_s} s"
    );
    assert!(
        slow.stderr.contains("lines dropped"),
        "the lost lines are said: {}",
        slow.stderr
    );
    // Frame intervals as with a plain file: the same rate, no long gap.
    let (m_plain, m_slow) = (quantile(&plain_dt, 0.5), quantile(&slow_dt, 0.5));
    assert!(
        m_slow <= 1.5 * m_plain + 0.005,
        "median interval {m_slow} s, baseline {m_plain} s"
    );
    let (max_plain, max_slow) = (quantile(&plain_dt, 1.0), quantile(&slow_dt, 1.0));
    assert!(
        max_slow <= max_plain.max(0.1) + 0.25,
        "longest frame gap {max_slow} s, baseline {max_plain} s"
    );
    // The whole run is as long, but for the end's wait for the stalled
    // pipe (at most 3 s).
    assert!(slow_s < plain_s + 10.0, "{slow_s} s, baseline {plain_s} s");
    // Ticks evenly spread: three in a row span at least half of two
    // periods (a burst would put 25 at one instant).
    let period_s = 0.01;
    // The ticks the pipe took reach into the stall.
    let stall_s = slow.frames[STALL_AT_FRAME]["t_s"].as_f64().expect("t_s");
    let last_read_s = slow_ticks.last().copied().unwrap_or(0.0);
    eprintln!(
        "slow pipe: the stall began near {stall_s:.2} s; ticks read up to {last_read_s:.2} s"
    );
    assert!(
        last_read_s > stall_s + 0.2,
        "the ticks read end at {last_read_s} s, the stall began at {stall_s} s"
    );
    for (what, ticks) in [("plain", &plain_ticks), ("slow", &slow_ticks)] {
        // The pipe's 2 kB/s holds about a hundred lines (fewer as lines grow).
        assert!(ticks.len() > 60, "{what}: {} ticks read", ticks.len());
        let span = shortest_three_ticks_s(ticks);
        assert!(
            span >= 0.9 * period_s,
            "{what}: three ticks within {span} s"
        );
    }
}
