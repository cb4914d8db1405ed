//! `chiron-replay FILE.mcap [--json] [--override SUSPENSION.yaml [--out FILE.csv]]` (also run
//! as `chirond replay …`), and `chiron-replay alter …` (a recording with one state value
//! changed). Exit codes: 0 every compared cycle identical (or an override written), 1 a
//! divergence, 2 an error or nothing comparable.

use chiron_replay::alter::{StateField, alter, strip_requests};
use chiron_replay::mirror::Mirror;
use chiron_replay::recording::Recording;
use chiron_replay::replay::{Report, replay};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Replay a chiron-monitor recording through chirond's RT loop, bit for bit.
#[derive(Debug, Parser)]
#[command(
    name = "chiron-replay",
    version,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    /// The MCAP recording (`chiron-monitor --record FILE.mcap --config CHIROND.yaml`).
    file: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Replay through this suspension file (config/controllers/suspension.yaml's shape)
    /// instead of the recorded controller of every impedance_control / omnisteering plugin,
    /// and write the new commands next to the recorded ones (CSV, see --out).
    #[arg(long = "override")]
    override_file: Option<PathBuf>,
    /// Where --override writes (default: FILE with `.override.csv` for `.mcap`).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Copy a recording with one state value changed (to check that replay catches it).
    Alter {
        /// Recording to read.
        input: PathBuf,
        /// Recording to write (must not exist).
        output: PathBuf,
        /// Sequence of the state to change.
        #[arg(long)]
        sequence: u64,
        /// Joint: its name (in the recording's joint list) or its index in HAL order.
        #[arg(long, default_value = "0")]
        joint: String,
        /// Field.
        #[arg(long, value_enum, default_value = "position")]
        field: StateField,
        /// Added to the value.
        #[arg(long, default_value_t = 1e-3)]
        delta: f64,
    },
    /// Copy a recording without its applied requests (to check that replay needs them).
    StripRequests {
        /// Recording to read.
        input: PathBuf,
        /// Recording to write (must not exist).
        output: PathBuf,
    },
}

fn main() -> ExitCode {
    chiron_rt::exit::exit_code("chiron-replay", run(&Cli::parse()), 2)
}

fn run(cli: &Cli) -> anyhow::Result<ExitCode> {
    if let Some(Cmd::Alter {
        input,
        output,
        sequence,
        joint,
        field,
        delta,
    }) = &cli.command
    {
        let index = match joint.parse::<usize>() {
            Ok(i) => i,
            Err(_) => {
                let rec = Recording::read(input)?;
                rec.joint_lists
                    .iter()
                    .find_map(|l| {
                        l.joints[..(l.joint_count as usize).min(l.joints.len())]
                            .iter()
                            .position(|j| chiron_ipc_types::decode_name(&j.name) == joint)
                    })
                    .ok_or_else(|| {
                        anyhow::anyhow!("the recording's joint list has no joint '{joint}'")
                    })?
            }
        };
        let (old, new) = alter(input, output, *sequence, index, *field, *delta)?;
        println!(
            "{}",
            serde_json::json!({"event": "altered", "sequence": sequence, "joint": joint, "joint_index": index,
                "field": format!("{field:?}"), "old": old, "new": new})
        );
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(Cmd::StripRequests { input, output }) = &cli.command {
        let n = strip_requests(input, output)?;
        println!(
            "{}",
            serde_json::json!({"event": "stripped", "applied_requests_dropped": n})
        );
        return Ok(ExitCode::SUCCESS);
    }
    let file = cli
        .file
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("give the recording: chiron-replay FILE.mcap"))?;
    let t0 = Instant::now();
    let rec = Recording::read(file)?;
    let mirror = Mirror::create(&rec)?;
    let cfg = mirror.daemon_config(&rec, cli.override_file.as_deref())?;
    let report = replay(&rec, &cfg, cli.override_file.is_some())?;
    let run_time_s = t0.elapsed().as_secs_f64();
    if let Some(o) = &cli.override_file {
        let out = cli
            .out
            .clone()
            .unwrap_or_else(|| file.with_extension("override.csv"));
        let differing = write_override(&report, &rec, &out)?;
        if cli.json {
            println!(
                "{}",
                serde_json::json!({
                    "event": "override", "override": o.display().to_string(),
                    "out": out.display().to_string(),
                    "cycles_written": report.pairs.len(),
                    "cycles_differing": differing,
                    "states_fed": report.states_fed,
                    "history_end": report.history_end.as_ref().map(|h| h.reason.clone()),
                    "run_time_s": run_time_s,
                })
            );
        } else {
            println!(
                "replayed {} states through {}: {} commands written to {} ({} differ from the recorded ones) in {:.2} s",
                report.states_fed,
                o.display(),
                report.pairs.len(),
                out.display(),
                differing,
                run_time_s
            );
        }
        return Ok(if report.pairs.is_empty() {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        });
    }
    if cli.json {
        println!("{}", report.to_json(run_time_s));
    } else {
        print!("{}", report.to_text(run_time_s));
    }
    Ok(exit_code(&report))
}

/// 0: compared and identical; 1: a divergence; 2: nothing compared.
fn exit_code(r: &Report) -> ExitCode {
    if r.cycles_diverged > 0 {
        ExitCode::from(1)
    } else if r.cycles_compared == 0 {
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    }
}

/// The override's CSV: one row per replayed cycle and joint (HAL order), the recorded
/// set-point and the override's side by side. Returns the cycles whose commands differ.
fn write_override(r: &Report, rec: &Recording, out: &Path) -> anyhow::Result<u64> {
    let f = std::fs::File::create(out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", out.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(
        w,
        "sequence,state_stamp_ns,joint_index,joint,mode_recorded,tau_ff_recorded,q_ref_recorded,qd_ref_recorded,kp_recorded,kd_recorded,mode_override,tau_ff_override,q_ref_override,qd_ref_override,kp_override,kd_override"
    )?;
    let mut differing = 0;
    for (recorded, new) in &r.pairs {
        let names: Vec<String> = rec
            .joint_lists
            .iter()
            .find(|l| l.hal_epoch == new.header.hal_epoch)
            .map(|l| {
                l.joints[..(l.joint_count as usize).min(l.joints.len())]
                    .iter()
                    .map(|j| chiron_ipc_types::decode_name(&j.name).to_string())
                    .collect()
            })
            .unwrap_or_default();
        if recorded.is_none_or(|c| !chiron_replay::compare::identical(&c, new)) {
            differing += 1;
        }
        let n = (new.header.joint_count as usize).min(new.joints.len());
        for j in 0..n {
            let o = &new.joints[j];
            let rec_cols = match recorded {
                Some(c) => {
                    let s = &c.joints[j];
                    format!(
                        "{},{:?},{:?},{:?},{:?},{:?}",
                        s.mode, s.tau_ff, s.q_ref, s.qd_ref, s.kp, s.kd
                    )
                }
                None => ",,,,,".to_string(),
            };
            writeln!(
                w,
                "{},{},{},{},{},{},{:?},{:?},{:?},{:?},{:?}",
                new.header.sequence,
                new.header.state_stamp_ns,
                j,
                names.get(j).map_or("", |s| s.as_str()),
                rec_cols,
                o.mode,
                o.tau_ff,
                o.q_ref,
                o.qd_ref,
                o.kp,
                o.kd
            )?;
        }
    }
    w.flush()?;
    Ok(differing)
}
