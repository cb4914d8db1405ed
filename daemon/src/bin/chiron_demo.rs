//! `chiron-demo`: the README's main job. Starts `chirond` and a HAL as real processes under a
//! private service prefix, lets the homing plugin bring the robot to its homing posture, and
//! prints the figures: cycles, deadline misses on both sides, the daemon's timing histograms
//! and the joint tracking error at the end.

use chiron_ipc_types::service;
use chiron_ipc_types::{HalMode, LoopState, ServiceNames};
use clap::Parser;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Runs chirond + a HAL with built-in defaults and reports what happened.
#[derive(Debug, Parser)]
#[command(name = "chiron-demo", version)]
struct Cli {
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// HAL binary to use (`chiron-dummy-hal` or `chiron-sim-hal`).
    #[arg(long, default_value = "chiron-dummy-hal")]
    hal: String,
}

fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let dir = std::env::current_exe()?
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_default();
    let p = dir.join(name);
    anyhow::ensure!(
        p.is_file(),
        "{} not found next to chiron-demo (build the workspace binaries)",
        p.display()
    );
    Ok(p)
}

/// SIGINT, wait up to 5 s (then SIGKILL), and return what the process printed on stdout.
fn stop(child: &mut Child) -> String {
    use std::io::Read;
    // SAFETY: signal our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end && !matches!(child.try_wait(), Ok(Some(_))) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
    let mut out = String::new();
    if let Some(mut o) = child.stdout.take() {
        let _ = o.read_to_string(&mut out);
    }
    out
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let prefix = format!("chiron_demo_{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    println!(
        "chiron-demo: chirond + {} for {:.0} s (service prefix {prefix})",
        cli.hal, cli.seconds
    );
    let node = service::create_node("chiron-demo")?;
    let status = service::daemon_status(&node, &names)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let hal_status = service::hal_status(&node, &names)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut daemon = Command::new(sibling("chirond")?)
        .env("CHIRON_SERVICE_PREFIX", &prefix)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let mut hal = Command::new(sibling(&cli.hal)?)
        .args(["--prio", "70"])
        .env("CHIRON_SERVICE_PREFIX", &prefix)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let start = Instant::now();
    let mut last = None;
    let mut last_hal = None;
    while start.elapsed().as_secs_f64() < cli.seconds {
        std::thread::sleep(Duration::from_millis(500));
        while let Ok(Some(s)) = status.receive() {
            last = Some(*s.payload());
        }
        while let Ok(Some(s)) = hal_status.receive() {
            last_hal = Some(*s.payload());
        }
        if let (Some(s), Some(h)) = (last, last_hal) {
            println!(
                "  t={:>4.1}s  loop={:<8} hal={:<6} ({}) cycles={:<6} misses={:<4} state->command p50 {:>6.1} µs p99 {:>6.1} µs",
                start.elapsed().as_secs_f64(),
                LoopState::from_u32(s.loop_state).as_str(),
                HalMode::from_u32(h.mode).as_str(),
                chiron_ipc_types::HalCause::from_u32(h.cause).as_str(),
                s.cycles,
                s.deadline_misses,
                s.state_to_command_us[0],
                s.state_to_command_us[1]
            );
        }
    }
    let hal_out = stop(&mut hal);
    let daemon_out = stop(&mut daemon);
    println!("\nHAL summary:    {}", hal_out.trim());
    println!("daemon summary: {}", daemon_out.trim());
    Ok(())
}
