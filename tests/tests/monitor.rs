//! `chiron-monitor` against a real `chirond` + `chiron-sim-hal` (MuJoCo, real time, rough
//! terrain, impedance control):
//! * a 10 s recording opens with the official `mcap` Python library (an independent reader):
//!   every channel has a schema, state and command channels hold one message per cycle (the
//!   HAL's and the daemon's own counts), the raw samples decode with the contract's layout;
//! * a Foxglove WebSocket client (Python `websockets`) gets serverInfo and advertise,
//!   subscribes, receives state messages at the daemon's rate divided by the decimation, and
//!   changes a leg's stiffness through the live parameter: a valid value is applied, an
//!   out-of-bounds one refused with the daemon's reason;
//! * the monitor stopped (SIGSTOP) for 2 s and then killed: the daemon's deadline misses and
//!   the HAL's missed commands do not change (dummy HAL at 5 ms: see that test).
//!
//! The Python readers live in the venv `scripts/setup-deps.sh` makes (`.deps/pyvenv`); without
//! it these tests fail and say so.

use chiron_ipc_types::LoopState;
use chiron_system_tests::witness::{StallWitness, monotonic_ns};
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, cleanup_dead_nodes, prefix_and_dir, repo_root, run_ok,
    start_monitor, start_tolerant_daemon, start_tolerant_dummy_hal, start_tolerant_sim_hal,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

const SECOND: Duration = Duration::from_secs(1);

const PLUGINS: &str = "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low}}\n";

/// The venv's Python with `mcap` and `websockets`; panics with the set-up command if missing.
fn python() -> PathBuf {
    let py = repo_root().join(".deps/pyvenv/bin/python");
    let ok = py.is_file()
        && std::process::Command::new(&py)
            .args(["-c", "import mcap, websockets"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} with the Python packages mcap and websockets is missing: run scripts/setup-deps.sh \
         (these tests read the monitor's output with independent readers)",
        py.display()
    );
    py
}

fn run_python(script: &str, args: &[&str], dir: &Path) -> serde_json::Value {
    let path = dir.join("check.py");
    std::fs::write(&path, script).unwrap();
    let out = run_ok(
        std::process::Command::new(python()).arg(&path).args(args),
        &format!("python {args:?} failed"),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("python printed no JSON ({e}): {text}"))
}

struct Rig {
    prefix: String,
    dir: Scratch,
    cfg: PathBuf,
    mon: Monitor,
    daemon: Proc,
}

fn rig(name: &str) -> Rig {
    let (prefix, dir) = prefix_and_dir(name);
    let cfg = dir.0.join("chirond.yaml");
    std::fs::write(&cfg, PLUGINS).unwrap();
    let mut mon = Monitor::new(&prefix);
    let daemon = start_tolerant_daemon(&prefix, &dir, &cfg);
    mon.wait_daemon_up();
    Rig {
        prefix,
        dir,
        cfg,
        mon,
        daemon,
    }
}

/// The simulator in real time on rough terrain, its thread at SCHED_FIFO 70 (the emulated
/// hardware must not be starved by a loaded test machine).
fn start_sim(r: &Rig, max_cycles: Option<u64>) -> Proc {
    let max = max_cycles.map(|m| m.to_string());
    let mut args = vec!["--scenario", "rough", "--seed", "7", "--prio", "70"];
    if let Some(m) = &max {
        args.extend(["--max-cycles", m.as_str()]);
    }
    start_tolerant_sim_hal(&r.prefix, &r.dir, &args)
}

const MCAP_CHECK: &str = r#"
import json, struct, sys
from mcap.reader import make_reader

out = {"channels": {}, "attachments": [], "metadata": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for cid, ch in summary.channels.items():
        sc = summary.schemas.get(ch.schema_id)
        out["channels"][ch.topic] = {
            "schema_id": ch.schema_id,
            "schema_name": sc.name if sc else None,
            "schema_encoding": sc.encoding if sc else None,
            "schema_len": len(sc.data) if sc else 0,
            "message_encoding": ch.message_encoding,
            "count": summary.statistics.channel_message_counts.get(cid, 0),
        }
    f.seek(0)
    reader = make_reader(f)
    for a in reader.iter_attachments():
        out["attachments"].append({"name": a.name, "media_type": a.media_type, "size": len(a.data)})
    f.seek(0)
    reader = make_reader(f)
    for m in reader.iter_metadata():
        out["metadata"][m.name] = dict(m.metadata)
    f.seek(0)
    reader = make_reader(f)
    seqs, stamp_ok, versions, sizes, json_ok = [], True, set(), set(), True
    cmd_n = 0
    for schema, channel, message in reader.iter_messages():
        if channel.topic == "/chiron/raw/state":
            d = message.data
            sizes.add(len(d))
            version, count, epoch, seq, stamp = struct.unpack_from("<IIQQQ", d, 0)
            versions.add(version)
            seqs.append(seq)
            stamp_ok = stamp_ok and (message.log_time == stamp)
        elif channel.topic == "/chiron/raw/command":
            cmd_n += 1
        elif channel.message_encoding == "json":
            try:
                json.loads(message.data)
            except Exception:
                json_ok = False
    out["raw_state"] = {
        "n": len(seqs), "sizes": sorted(sizes), "versions": sorted(versions),
        "consecutive": all(b == a + 1 for a, b in zip(seqs, seqs[1:])),
        "first": seqs[0] if seqs else None, "last": seqs[-1] if seqs else None,
        "log_time_is_stamp": stamp_ok,
    }
    out["raw_command_n"] = cmd_n
    out["json_ok"] = json_ok
print(json.dumps(out))
"#;

/// Asserts that the JSON array of strings `list` (topics, parameter names) holds every one
/// of `expected`.
fn assert_contains_all(list: &serde_json::Value, expected: &[&str]) {
    let have: Vec<&str> = list
        .as_array()
        .unwrap_or_else(|| panic!("not an array: {list}"))
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    for e in expected {
        assert!(have.contains(e), "{e} missing: {have:?}");
    }
}

#[test]
fn a_ten_second_rough_terrain_recording_opens_with_the_mcap_python_reader() {
    python();
    let mut r = rig("mcap");
    let file = r.dir.0.join("run.mcap");
    let controller = repo_root().join("config/controllers/stack_problem_low.yaml");
    let mut monitor = start_monitor(
        &r.prefix,
        &r.dir,
        &[
            "--record",
            file.to_str().unwrap(),
            "--config",
            r.cfg.to_str().unwrap(),
            "--controller",
            controller.to_str().unwrap(),
        ],
    );

    // 5000 cycles of 2 ms: 10 s of simulated rough terrain.
    let mut sim = start_sim(&r, Some(5000));
    let code = sim.wait_exit(120 * SECOND).expect("sim finishes");
    assert_eq!(code, Some(0), "sim-hal: {}", sim.stderr());
    let hal = sim.json_event("hal_exit").expect("HAL summary");
    // The daemon's counters once the HAL has gone (it answers no more states).
    std::thread::sleep(Duration::from_millis(500));
    let d = r
        .mon
        .wait_daemon("status after the run", 5 * SECOND, |_| true);
    assert_eq!(monitor.stop(10 * SECOND), Some(0), "{}", monitor.stderr());
    let summary = monitor.json_event("monitor_exit").expect("monitor summary");
    assert_eq!(r.daemon.stop(5 * SECOND), Some(0), "{}", r.daemon.stderr());
    eprintln!("HAL: {hal}");
    eprintln!("monitor: {summary}");
    eprintln!(
        "daemon: cycles {} deadline misses {}",
        d.cycles, d.deadline_misses
    );

    let v = run_python(MCAP_CHECK, &[file.to_str().unwrap()], &r.dir.0);
    let chans = v["channels"].as_object().expect("channels");
    eprintln!("mcap channels:");
    for (topic, c) in chans {
        eprintln!(
            "  {topic:<26} {:>6} msgs  {} [{}] ({})",
            c["count"], c["schema_name"], c["schema_encoding"], c["message_encoding"]
        );
    }
    let expected_topics = [
        "/chiron/raw/state",
        "/chiron/raw/command",
        "/chiron/raw/joints",
        "/joint_states",
        "/imu",
        "/tf",
        "/chiron/torque",
        "/chiron/joint_commands",
        "/chiron/telemetry",
        "/chiron/leg1/wrench",
        "/chiron/leg2/wrench",
        "/chiron/leg3/wrench",
        "/chiron/leg4/wrench",
        "/chiron/daemon_status",
        "/chiron/hal_status",
        "/chiron/log",
        "/chiron/raw/applied_requests",
    ];
    for t in expected_topics {
        let c = chans.get(t).unwrap_or_else(|| panic!("no channel {t}"));
        assert!(
            c["schema_id"].as_u64().unwrap_or(0) > 0
                && c["schema_len"].as_u64().unwrap_or(0) > 0
                && !c["schema_name"].as_str().unwrap_or("").is_empty(),
            "{t} has no schema: {c}"
        );
        if t == "/chiron/raw/applied_requests" {
            // no request is made in this run (tests/tests/replay.rs records some)
            assert_eq!(c["count"], summary["applied_requests"], "{t}: {c}");
            continue;
        }
        assert!(c["count"].as_u64().unwrap_or(0) > 0, "{t} is empty: {c}");
    }
    assert_eq!(chans.len(), expected_topics.len());
    let count = |t: &str| chans[t]["count"].as_u64().unwrap();
    // One message per cycle: every state the HAL published, every command the daemon sent.
    let hal_cycles = hal["cycles"].as_u64().unwrap();
    assert_eq!(
        count("/chiron/raw/state"),
        hal_cycles,
        "states vs HAL cycles"
    );
    assert_eq!(count("/joint_states"), hal_cycles);
    assert_eq!(count("/tf"), hal_cycles);
    assert_eq!(
        count("/chiron/raw/command"),
        d.cycles,
        "commands vs the daemon's cycles"
    );
    assert_eq!(count("/chiron/joint_commands"), d.cycles);
    assert_eq!(summary["state_sequence_gaps"], 0, "{summary}");
    assert_eq!(summary["queue_dropped"], 0, "{summary}");
    for leg in 1..=4 {
        assert_eq!(
            count(&format!("/chiron/leg{leg}/wrench")),
            count("/chiron/telemetry")
        );
    }
    eprintln!(
        "telemetry samples {} of {} daemon cycles",
        count("/chiron/telemetry"),
        d.cycles
    );
    // The raw samples decode with the contract's layout.
    let raw = &v["raw_state"];
    assert_eq!(raw["consecutive"], true, "{raw}");
    assert_eq!(raw["log_time_is_stamp"], true, "{raw}");
    assert_eq!(raw["versions"], serde_json::json!([2]), "{raw}");
    assert_eq!(
        raw["sizes"],
        serde_json::json!([std::mem::size_of::<chiron_ipc_types::RobotState>()])
    );
    assert_eq!(
        chans["/chiron/raw/state"]["schema_name"],
        "chiron::RobotState_v2"
    );
    assert_eq!(
        chans["/chiron/raw/state"]["schema_encoding"],
        "chiron.repr_c.v2"
    );
    assert_eq!(
        chans["/joint_states"]["schema_name"],
        "foxglove.JointStates"
    );
    assert_eq!(v["json_ok"], true);
    // Self-contained: the configuration, the URDF, the robot file and the controller file.
    let names: Vec<String> = v["attachments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["name"].as_str().unwrap().to_string())
        .collect();
    eprintln!("attachments: {names:?}");
    assert!(names.contains(&r.cfg.display().to_string()), "{names:?}");
    assert!(
        names.iter().any(|n| n.contains("centauro.urdf")),
        "{names:?}"
    );
    assert!(
        names.iter().any(|n| n.contains("centauro.yaml")),
        "{names:?}"
    );
    assert!(
        names.contains(&controller.display().to_string()),
        "{names:?}"
    );
    let meta = &v["metadata"]["chiron"];
    assert_eq!(meta["schema_version"], "2", "{meta}");
    assert_eq!(meta["hal_kind"], "sim", "{meta}");
    // what replay needs to rebuild the daemon from the recording
    assert_eq!(meta["daemon_config"], r.cfg.display().to_string(), "{meta}");
    assert!(!meta["cwd"].as_str().unwrap_or("").is_empty(), "{meta}");
}

const WS_CLIENT: &str = r#"
import asyncio, json, struct, sys, time
import websockets

PORT, DECIM, SECONDS = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
VALID = [float(x) for x in sys.argv[4].split(",")]
BAD = [float(x) for x in sys.argv[5].split(",")]

async def main():
    out = {}
    async with websockets.connect(f"ws://127.0.0.1:{PORT}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        info = json.loads(await ws.recv())
        adv = json.loads(await ws.recv())
        out["server_info"] = info
        topics = {c["topic"]: c for c in adv["channels"]}
        out["advertised"] = sorted(topics)
        out["schemas_present"] = all(c.get("schemaName") and c.get("schema") for c in adv["channels"])
        state_id = topics["/chiron/raw/state"]["id"]
        js_id = topics["/joint_states"]["id"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": state_id}, {"id": 8, "channelId": js_id}]}))
        seqs, state_times, js_times, t0, wall = [], [], set(), None, None
        while True:
            m = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(m, bytes) and m[0] == 1:
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                if t0 is None:
                    t0 = time.monotonic()
                if sub == 7 and wall is None:
                    seqs.append(struct.unpack_from("<Q", m, 13 + 16)[0])
                    state_times.append(log_time)
                elif sub == 8:
                    json.loads(m[13:])
                    js_times.add(log_time)
            if wall is None and t0 is not None and time.monotonic() - t0 >= SECONDS:
                wall = time.monotonic() - t0
            # After the window, wait for the joint states of the window's last state sample
            # (the two channels interleave), at most 2 s.
            if wall is not None and (state_times[-1] in js_times or time.monotonic() - t0 > SECONDS + 2):
                break
        out["wall_s"] = wall
        out["states"] = len(seqs)
        out["joint_states_missing"] = sum(1 for t in state_times if t not in js_times)
        out["first"], out["last"] = seqs[0], seqs[-1]
        out["diffs"] = sorted(set(b - a for a, b in zip(seqs, seqs[1:])))
        out["diff_is_decim"] = sum(1 for a, b in zip(seqs, seqs[1:]) if b - a == DECIM)
        await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [7, 8]}))

        async def answer(want_id):
            statuses = []
            while True:
                m = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(m, bytes):
                    continue
                j = json.loads(m)
                if j["op"] == "status":
                    statuses.append(j)
                if j["op"] == "parameterValues" and j.get("id") == want_id:
                    return j, statuses
        await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "all"}))
        allp, _ = await answer("all")
        out["parameters"] = sorted(p["name"] for p in allp["parameters"])
        out["robot_description_len"] = len(next(p["value"] for p in allp["parameters"] if p["name"] == "/robot_description"))
        await ws.send(json.dumps({"op": "setParameters", "id": "good", "parameters": [
            {"name": "/chiron/leg1/stiffness", "value": VALID, "type": "float64_array"}]}))
        good, good_st = await answer("good")
        out["good"] = good["parameters"]
        out["good_status"] = good_st
        await ws.send(json.dumps({"op": "setParameters", "id": "bad", "parameters": [
            {"name": "/chiron/leg1/stiffness", "value": BAD, "type": "float64_array"}]}))
        bad, bad_st = await answer("bad")
        out["bad"] = bad["parameters"]
        out["bad_status"] = bad_st
    print(json.dumps(out))

asyncio.run(main())
"#;

#[test]
fn a_foxglove_client_receives_states_at_the_daemon_rate_and_sets_stiffness() {
    python();
    let r = rig("foxglove");
    let decim = 5u64;
    let mut sim = start_sim(&r, None);
    let mut r = r;
    r.mon
        .wait_daemon("running on the simulator", 20 * SECOND, |s| {
            s.loop_state == LoopState::Running as u32 && s.cycles > 500
        });
    let d = decim.to_string();
    let mut monitor = start_monitor(
        &r.prefix,
        &r.dir,
        &["--foxglove", "--port", "0", "--decimation", &d],
    );

    let port = monitor.json_event("monitor_ready").expect("ready")["foxglove_port"]
        .as_u64()
        .expect("port")
        .to_string();
    let valid = "10000,10000,800,2000,2000,0";
    let bad = "1e9,10000,500,2000,2000,0";
    let v = run_python(WS_CLIENT, &[&port, &d, "2.0", valid, bad], &r.dir.0);
    let hal = r.mon.hal().expect("HAL status");
    assert_eq!(monitor.stop(5 * SECOND), Some(0), "{}", monitor.stderr());
    // `chironctl record FILE.mcap` hands the recording to chiron-monitor.
    let ctl_file = r.dir.0.join("ctl.mcap");
    let _out = run_ok(
        std::process::Command::new(bin("chironctl"))
            .args(["record", ctl_file.to_str().unwrap(), "--seconds", "1"])
            .env("CHIRON_SERVICE_PREFIX", &r.prefix),
        "chironctl record .mcap",
    );
    let ctl = run_python(MCAP_CHECK, &[ctl_file.to_str().unwrap()], &r.dir.0);
    eprintln!(
        "chironctl record ctl.mcap --seconds 1: {} states",
        ctl["raw_state"]["n"]
    );
    assert!(
        ctl["raw_state"]["n"].as_u64().unwrap() > 100,
        "{}",
        ctl["raw_state"]
    );
    sim.stop(5 * SECOND);
    r.daemon.stop(5 * SECOND);

    eprintln!(
        "foxglove: subprotocol {} | {} state messages in {:.2} s wall, seq {}..{}, diffs {} | joint_states missing {}",
        v["subprotocol"],
        v["states"],
        v["wall_s"].as_f64().unwrap_or(0.0),
        v["first"],
        v["last"],
        v["diffs"],
        v["joint_states_missing"]
    );
    eprintln!("HAL real-time factor {:.3}", hal.real_time_factor);
    assert_eq!(v["subprotocol"], "foxglove.sdk.v1");
    assert_eq!(v["server_info"]["op"], "serverInfo");
    assert_eq!(v["server_info"]["name"], "chiron-monitor");
    assert_eq!(v["schemas_present"], true);
    assert_contains_all(
        &v["advertised"],
        &[
            "/chiron/raw/state",
            "/joint_states",
            "/tf",
            "/chiron/telemetry",
            "/chiron/log",
        ],
    );
    // Every decimation-th state, none lost: the sequence advances by exactly the decimation.
    let states = v["states"].as_u64().unwrap();
    let span = v["last"].as_u64().unwrap() - v["first"].as_u64().unwrap();
    assert_eq!(v["diffs"], serde_json::json!([decim]), "{v}");
    assert_eq!(span / decim + 1, states);
    // At the daemon's rate: 2 s of a 2 ms loop (scaled by the simulator's real-time factor)
    // divided by the decimation; stated bound ±15 %.
    let wall = v["wall_s"].as_f64().unwrap();
    let expected = wall / 0.002 / decim as f64 * hal.real_time_factor;
    assert!(
        (states as f64 - expected).abs() < 0.15 * expected,
        "{states} state messages in {wall:.2} s, expected ≈{expected:.0}"
    );
    // The same decimated samples on the JSON channel (matched by log time).
    assert_eq!(v["joint_states_missing"], 0, "{v}");
    // Parameters: the robot description for the 3D panel, the plugins, the stiffness.
    assert_contains_all(
        &v["parameters"],
        &[
            "/robot_description",
            "/chiron/leg1/stiffness",
            "/chiron/plugins/impedance_control/running",
            "/chiron/monitor/decimation",
        ],
    );
    assert!(v["robot_description_len"].as_u64().unwrap() > 1000);
    // A valid stiffness: applied (the daemon answered ok), the new value comes back.
    assert_eq!(
        v["good"][0]["value"],
        serde_json::json!([10000.0, 10000.0, 800.0, 2000.0, 2000.0, 0.0]),
        "{v}"
    );
    assert_eq!(v["good_status"], serde_json::json!([]), "{v}");
    // Out of bounds: refused with the daemon's reason; the value stays the valid one.
    let st = &v["bad_status"][0];
    assert_eq!(st["level"], 2, "{v}");
    let msg = st["message"].as_str().unwrap_or("");
    assert!(
        msg.contains("refused by chirond")
            && msg.contains("stiffness[0]")
            && msg.contains("outside"),
        "{msg}"
    );
    assert_eq!(v["bad"][0]["value"], v["good"][0]["value"]);
    eprintln!("refusal: {msg}");
}

/// The rig of this test is the lightest one that still has the daemon and a HAL at real-time
/// priority: the dummy HAL (no physics) at a 5 ms period, SCHED_FIFO 70. On this 2-core machine
/// shared with parallel builds and other real-time tests, a 2 ms loop with MuJoCo misses a
/// deadline every few seconds with no monitor at all (measured: 13 misses in 10 s at load 15),
/// which would hide what this test looks for. What a monitor could do to the daemon (block its
/// publisher, exhaust its sample pool) does not depend on the period.
#[test]
fn a_stalled_or_killed_monitor_does_not_change_the_daemons_deadline_misses() {
    let witness = StallWitness::start(Duration::from_millis(2));
    let r = rig("monitor_stall");
    let mut sim =
        start_tolerant_dummy_hal(&r.prefix, &r.dir, &["--prio", "70", "--period", "0.005"]);
    let mut r = r;
    r.mon
        .wait_daemon("running on the dummy HAL", 20 * SECOND, |s| {
            s.loop_state == LoopState::Running as u32 && s.cycles > 200
        });
    let file = r.dir.0.join("stall.mcap");
    let mut monitor = start_monitor(
        &r.prefix,
        &r.dir,
        &[
            "--record",
            file.to_str().unwrap(),
            "--foxglove",
            "--port",
            "0",
        ],
    );

    std::thread::sleep(SECOND);
    // (cycles, deadline misses, HAL missed commands, when read (CLOCK_MONOTONIC ns))
    let counters = |m: &mut Monitor| {
        std::thread::sleep(Duration::from_millis(250)); // a fresh ~10 Hz status
        let d = m.daemon().expect("daemon status");
        let h = m.hal().expect("HAL status");
        (
            d.cycles,
            d.deadline_misses,
            h.missed_commands,
            monotonic_ns(),
        )
    };
    let before = counters(&mut r.mon);
    std::thread::sleep(2 * SECOND);
    let running = counters(&mut r.mon);
    monitor.signal(libc::SIGSTOP);
    std::thread::sleep(2 * SECOND);
    let stalled = counters(&mut r.mon);
    monitor.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    monitor.kill9();
    std::thread::sleep(2 * SECOND);
    let killed = counters(&mut r.mon);
    sim.stop(5 * SECOND);
    r.daemon.stop(5 * SECOND);
    cleanup_dead_nodes();
    eprintln!("(cycles, deadline misses, HAL missed commands, read at ns):");
    eprintln!("  monitor running, start of window: {before:?}");
    eprintln!("  after 2 s with the monitor running: {running:?}");
    eprintln!("  after 2 s with the monitor stopped (SIGSTOP): {stalled:?}");
    eprintln!("  2 s after SIGKILL: {killed:?}");
    // 2 s at 5 ms is 400 cycles.
    assert!(
        stalled.0 > running.0 + 350,
        "the loop kept cycling: {stalled:?}"
    );
    assert!(
        killed.0 > stalled.0 + 350,
        "the loop kept cycling: {killed:?}"
    );
    // No misses in a window but those a machine stall the witness saw explains (this shared
    // VM freezes a virtual CPU for 20 ms and more now and then; a monitor that blocked the
    // daemon's publisher or exhausted its samples would miss with no stall seen). A status
    // read can be up to 350 ms old (10 Hz, plus the 250 ms wait): the window starts that
    // much before the earlier read.
    let witness = &witness;
    let check = |what: &str, a: (u64, u64, u64, u64), b: (u64, u64, u64, u64)| {
        let (from, to) = (a.3.saturating_sub(350_000_000), b.3);
        let explained = witness.explainable_misses(from, to, 5_000_000);
        let (misses, hal_missed) = (b.1 - a.1, b.2 - a.2);
        eprintln!(
            "  {what}: {misses} misses, {hal_missed} HAL missed commands; stalls seen {:?} explain {explained}",
            witness.stalls_between(from, to)
        );
        assert!(
            misses <= explained && hal_missed <= explained,
            "{what}: {misses} deadline misses and {hal_missed} HAL missed commands, of which \
             the stalls the witness saw explain {explained}: {:?}",
            witness.stalls_between(from, to)
        );
    };
    assert!(
        witness.real_time,
        "the stall witness needs SCHED_FIFO (root)"
    );
    check("monitor merely running", before, running);
    check("monitor stopped (SIGSTOP)", running, stalled);
    check("monitor killed (SIGKILL)", stalled, killed);
}
