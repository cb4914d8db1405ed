//! `chiron-ipc-probe`: what one process may do with Chiron's iceoryx2 services and files, for
//! the privilege system test (tests/tests/privilege.rs), run there as different users.
//!
//! Modes (service prefix from CHIRON_SERVICE_PREFIX, root path from CHIRON_IPC_ROOT):
//! * `state MS`: subscribe to the robot state and wait up to MS ms for one sample;
//! * `command`: create a publisher on the joint-command service and send one zero command;
//! * `telemetry LEG BELOW MS`: wait up to MS ms until every one of leg LEG's (0..3) stiffness
//!   eigenvalues K_ω is at most BELOW in magnitude; prints them;
//! * `open PATH...`: try to open each file for reading and for writing.
//!
//! Prints one JSON line (`{"ok": true, ...}` or `{"ok": false, "error": "..."}`), and exits
//! 0 on success, 1 on refusal, 2 on bad arguments.

use chiron_ipc_types::{JointCommand, ServiceNames, Zeroed, service};
use std::process::ExitCode;
use std::time::{Duration, Instant};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = ServiceNames::from_env();
    let result = match args.first().map(String::as_str) {
        Some("state") => state(&names, ms(args.get(1))),
        Some("command") => command(&names),
        Some("telemetry") => {
            let leg: usize = args
                .get(1)
                .and_then(|a| a.parse().ok())
                .unwrap_or(usize::MAX);
            let value: f64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(f64::NAN);
            if leg >= chiron_ipc_types::MAX_LEGS || !value.is_finite() {
                eprintln!("usage: chiron-ipc-probe telemetry LEG BELOW MS");
                return ExitCode::from(2);
            }
            telemetry(&names, leg, value, ms(args.get(3)))
        }
        Some("open") => open(&args[1..]),
        _ => {
            eprintln!(
                "usage: chiron-ipc-probe state MS | command | telemetry LEG BELOW MS | open PATH..."
            );
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(v) => {
            println!("{v}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            println!("{}", serde_json::json!({"ok": false, "error": e}));
            eprintln!("chiron-ipc-probe: {e}");
            ExitCode::from(1)
        }
    }
}

fn ms(a: Option<&String>) -> Duration {
    Duration::from_millis(a.and_then(|a| a.parse().ok()).unwrap_or(2000))
}

fn state(names: &ServiceNames, timeout: Duration) -> Result<serde_json::Value, String> {
    let node = service::create_node("chiron-probe").map_err(|e| e.to_string())?;
    let svc = service::state(&node, names).map_err(|e| e.to_string())?;
    let sub = service::subscribe(&svc, "state").map_err(|e| e.to_string())?;
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if let Ok(Some(s)) = sub.receive() {
            return Ok(serde_json::json!({"ok": true, "sequence": s.payload().header.sequence}));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Err(format!(
        "no state sample on '{}' within {timeout:?}",
        names.state
    ))
}

fn command(names: &ServiceNames) -> Result<serde_json::Value, String> {
    let node = service::create_node("chiron-probe").map_err(|e| e.to_string())?;
    let publisher = service::command(&node, names)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("cannot publish on '{}': {e:?}", names.command))?;
    let n = publisher
        .send_copy(JointCommand::zeroed())
        .map_err(|e| format!("cannot send on '{}': {e:?}", names.command))?;
    Ok(serde_json::json!({"ok": true, "delivered": n}))
}

fn telemetry(
    names: &ServiceNames,
    leg: usize,
    value: f64,
    timeout: Duration,
) -> Result<serde_json::Value, String> {
    let node = service::create_node("chiron-probe").map_err(|e| e.to_string())?;
    let svc = service::telemetry(&node, names).map_err(|e| e.to_string())?;
    let sub = service::subscribe(&svc, "telemetry").map_err(|e| e.to_string())?;
    let end = Instant::now() + timeout;
    let mut last = None;
    while Instant::now() < end {
        while let Ok(Some(s)) = sub.receive() {
            let k = s.payload().legs[leg].stiffness_eigen;
            if k.iter().all(|&x| x.abs() <= value) {
                return Ok(serde_json::json!({"ok": true, "stiffness_eigen": k}));
            }
            last = Some(k);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Err(format!(
        "leg {leg}'s stiffness eigenvalues never all fell to {value} or below within {timeout:?}; last {last:?}"
    ))
}

fn open(paths: &[String]) -> Result<serde_json::Value, String> {
    let mut opened = Vec::new();
    let mut refused = Vec::new();
    for p in paths {
        for (what, write) in [("read", false), ("write", true)] {
            match std::fs::OpenOptions::new()
                .read(!write)
                .write(write)
                .open(p)
            {
                Ok(_) => opened.push(format!("{p} ({what})")),
                Err(e) => refused.push(format!("{p} ({what}): {e}")),
            }
        }
    }
    if opened.is_empty() {
        Err(format!("every open refused: {}", refused.join("; ")))
    } else {
        Ok(serde_json::json!({"ok": true, "opened": opened, "refused": refused}))
    }
}
