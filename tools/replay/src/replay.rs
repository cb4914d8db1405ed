//! The replay: chirond's own [`RtLoop`] over [`MemoryPorts`], fed the recorded states and
//! applied requests cycle by cycle, every command compared with the recorded one.
//!
//! **The clock comes from the recording.** A state arrives at its HAL stamp (`stamp_ns`); from
//! the moment the loop takes it, the clock reads the publish stamp of the recorded command that
//! answered it, so the command's `stamp_ns`, the deadline-miss verdict (`stamp > deadline`) and
//! the watchdog's origin are the recorded ones. Time moves only when the loop waits or sleeps
//! (to the next arrival, or to its own timeout: a HAL silent in the recording is lost in the
//! replay too), and by 1 µs per empty poll (a spinning wait ends). The state after states the
//! daemon skipped arrives at once: the daemon was late or stalled, not waiting (the HAL went
//! on publishing), and found it waiting when it ran again — so a stall is not mistaken for a
//! silent HAL.
//!
//! **Requests** go into the loop's request ring at the cycle the daemon applied them
//! ([`chiron_ipc_types::AppliedRequest`]): one applied after the cycle of state `S` is pushed
//! before the next state's iteration (its `apply_commands` runs it, as in the daemon); one
//! applied inside `S`'s cycle (a scheduled request that came due) is pushed before `S`'s
//! iteration with its HAL time, so the loop's schedule applies it in `S`'s cycle.
//!
//! **Complete input history.** Replay is exact only while the loop sees exactly the states the
//! daemon saw. The monitor is a non-RT subscriber and can lose samples, and a late daemon
//! skips states (it takes the newest of those waiting). So the replay starts at a HAL epoch's
//! first state (sequence 1: the daemon's state before its first recorded cycle is otherwise
//! unknown) and:
//! * a state with no recorded command, after the epoch's first answered state and before a
//!   point up to which **no command is missing** is a state the daemon skipped, and is not fed
//!   to the loop (the loop sees the same sequence gap the daemon saw). After the first answer
//!   of an epoch the loop answers every state it processes (valid → plugins or hold, invalid →
//!   hold at the last posture, unmappable → safe command), so an unanswered state there was
//!   never processed. "No command missing up to T" is the daemon's own evidence: a status
//!   sample at T whose `cycles` counter equals the recorded commands published up to T.
//!   The report gives the states so treated and the daemon's `skipped_states` at T;
//! * anywhere else the replay stops comparing at the first hole in the history: a missing state
//!   sequence (the monitor lost it), a command the replay produced for a state without a
//!   recorded one beyond T (the daemon skipped that state, or the monitor lost the command),
//!   or a request applied at a state the recording lacks. The report says where and why, and
//!   how many recorded commands were left uncompared.

use crate::compare::{Difference, first_difference, identical};
use crate::recording::Recording;
use chiron_daemon::config::DaemonConfig;
use chiron_daemon::control_service::{RequestBounds, validate};
use chiron_daemon::daemon::{build_plugins, safety_settings};
use chiron_daemon::ports::{LoopPorts, MemoryPorts};
use chiron_daemon::robot::RobotDescription;
use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtChannels, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::control::fault_kind;
use chiron_ipc_types::{JointCommand, decode_name};
use std::collections::HashMap;
use std::sync::Arc;

/// Where a replay stopped comparing, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryEnd {
    /// HAL epoch of the state where the history ends.
    pub hal_epoch: u64,
    /// Sequence of that state.
    pub sequence: u64,
    /// Why.
    pub reason: String,
}

/// The first divergence.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// HAL epoch of the cycle.
    pub hal_epoch: u64,
    /// The cycle: sequence of the state it answers.
    pub sequence: u64,
    /// Joint name (HAL order), when a set-point differs.
    pub joint_name: Option<String>,
    /// The difference (`None` when one side has no command at all).
    pub difference: Option<Difference>,
    /// What happened, in words.
    pub what: String,
}

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// State samples in the recording.
    pub states: u64,
    /// Commands in the recording.
    pub recorded_commands: u64,
    /// Applied requests in the recording.
    pub applied_requests: u64,
    /// States the loop was fed.
    pub states_fed: u64,
    /// Commands the replay produced.
    pub commands_produced: u64,
    /// Cycles compared (recorded and replayed command, or a recorded one the replay lacks).
    pub cycles_compared: u64,
    /// Compared cycles identical byte for byte.
    pub cycles_identical: u64,
    /// Compared cycles that differ.
    pub cycles_diverged: u64,
    /// The first of them.
    pub first_divergence: Option<Divergence>,
    /// Sequence of the first compared cycle.
    pub first_compared_sequence: Option<u64>,
    /// Compared cycles before the first divergence (all identical).
    pub identical_before_first_divergence: u64,
    /// The recorded applied requests: (request kind, state sequence, applied in that state's
    /// cycle), in the order applied.
    pub requests: Vec<(u32, u64, bool)>,
    /// States the daemon skipped (not fed to the loop; see the module doc).
    pub daemon_skipped: Vec<u64>,
    /// The daemon's own `skipped_states` counter at the evidence point (status sample).
    pub daemon_skipped_counter: Option<u64>,
    /// Where the complete input history ended (`None`: it covers the whole recording).
    pub history_end: Option<HistoryEnd>,
    /// Recorded commands not compared (before the replayable start or after the history end).
    pub commands_not_compared: u64,
    /// Per produced command (cycle order): the recorded and the replayed command.
    pub pairs: Vec<(Option<JointCommand>, JointCommand)>,
}

impl Report {
    /// True when something was compared and every compared cycle is identical.
    pub fn ok(&self) -> bool {
        self.cycles_compared > 0 && self.cycles_diverged == 0
    }

    /// One JSON object (the `--json` output).
    pub fn to_json(&self, run_time_s: f64) -> serde_json::Value {
        serde_json::json!({
            "event": "replay",
            "ok": self.ok(),
            "states": self.states,
            "recorded_commands": self.recorded_commands,
            "applied_requests": self.applied_requests,
            "states_fed": self.states_fed,
            "commands_produced": self.commands_produced,
            "cycles_compared": self.cycles_compared,
            "cycles_identical": self.cycles_identical,
            "cycles_diverged": self.cycles_diverged,
            "commands_not_compared": self.commands_not_compared,
            "first_compared_sequence": self.first_compared_sequence,
            "daemon_skipped_states": self.daemon_skipped,
            "requests": self.requests.iter().map(|&(kind, seq, in_cycle)| serde_json::json!({
                "kind": kind, "state_sequence": seq, "in_cycle": in_cycle,
            })).collect::<Vec<_>>(),
            "daemon_skipped_counter": self.daemon_skipped_counter,
            "identical_before_first_divergence": self.identical_before_first_divergence,
            "first_divergence": self.first_divergence.as_ref().map(|d| serde_json::json!({
                "hal_epoch": d.hal_epoch,
                "cycle": d.sequence,
                "joint_index": d.difference.as_ref().and_then(|x| x.joint),
                "joint": d.joint_name,
                "field": d.difference.as_ref().map(|x| x.field),
                "recorded": d.difference.as_ref().map(|x| x.recorded.clone()),
                "replayed": d.difference.as_ref().map(|x| x.replayed.clone()),
                "what": d.what,
            })),
            "history_end": self.history_end.as_ref().map(|h| serde_json::json!({
                "hal_epoch": h.hal_epoch, "sequence": h.sequence, "reason": h.reason,
            })),
            "run_time_s": run_time_s,
        })
    }

    /// Human-readable lines (the default output).
    pub fn to_text(&self, run_time_s: f64) -> String {
        let mut s = format!(
            "replayed {} of {} states ({} applied requests) in {:.2} s: {} cycles compared, {} identical, {} diverged; {} recorded commands not compared\n",
            self.states_fed,
            self.states,
            self.applied_requests,
            run_time_s,
            self.cycles_compared,
            self.cycles_identical,
            self.cycles_diverged,
            self.commands_not_compared
        );
        if !self.daemon_skipped.is_empty() {
            s += &format!(
                "states the daemon skipped (not fed; its skipped_states counter says {}): {:?}\n",
                self.daemon_skipped_counter
                    .map_or("nothing".to_string(), |c| c.to_string()),
                self.daemon_skipped
            );
        }
        if let Some(h) = &self.history_end {
            s += &format!(
                "input history complete up to epoch {:016x} sequence {}: {}\n",
                h.hal_epoch, h.sequence, h.reason
            );
        }
        if let Some(d) = &self.first_divergence {
            s += &format!(
                "FIRST DIVERGENCE at cycle {} (epoch {:016x}): {}",
                d.sequence, d.hal_epoch, d.what
            );
            if let Some(x) = &d.difference {
                let joint = match (x.joint, &d.joint_name) {
                    (Some(j), Some(n)) => format!("joint {j} ({n}) "),
                    (Some(j), None) => format!("joint {j} "),
                    _ => "header ".to_string(),
                };
                s += &format!(
                    ": {joint}field {} recorded {} replayed {}",
                    x.field, x.recorded, x.replayed
                );
            }
            s += "\n";
        } else if self.ok() {
            s += "every compared cycle is identical byte for byte\n";
        }
        s
    }
}

/// The loop settings the daemon derives from `cfg` (`chiron_daemon::daemon::run`), with the
/// recorded commander id and fault injection as the recording shows it.
pub fn loop_config(
    cfg: &DaemonConfig,
    robot: &RobotDescription,
    commander_id: u64,
    fault_injection: bool,
) -> anyhow::Result<LoopConfig> {
    // the daemon's own conversion, so a replay cannot drift from what chirond ran
    Ok(chiron_daemon::daemon::loop_config(
        cfg,
        commander_id,
        safety_settings(cfg, robot)?,
        fault_injection,
    ))
}

/// Replays `rec` through the plugins `cfg` builds. `keep_pairs`: keep every produced command
/// with its recorded one in [`Report::pairs`] (for `--override`'s output).
pub fn replay(rec: &Recording, cfg: &DaemonConfig, keep_pairs: bool) -> anyhow::Result<Report> {
    let robot = RobotDescription::load(cfg)?;
    let plugins = build_plugins(cfg, &robot)?;
    let plugin_kinds: Vec<(String, String)> = plugins
        .iter()
        .map(|p| (p.name.clone(), p.plugin.kind().to_string()))
        .collect();
    // the attached configuration must be the one the daemon ran: the same plugins, in order
    if let Some(names) = &rec.plugin_names {
        let ours: Vec<&str> = plugin_kinds.iter().map(|(n, _)| n.as_str()).collect();
        anyhow::ensure!(
            names.iter().map(String::as_str).eq(ours.iter().copied()),
            "the recorded daemon ran the plugins {names:?}, the attached configuration {} builds {ours:?}: it is not the configuration chirond ran",
            cfg.source
        );
    }
    // the recorded requests as the RT thread got them (same validation as the daemon's)
    let bounds = RequestBounds::default();
    let mut requests = Vec::with_capacity(rec.applied.len());
    for (i, a) in rec.applied.iter().enumerate() {
        let cmd = validate(&a.request, &plugin_kinds, &bounds).map_err(|e| {
            anyhow::anyhow!(
                "recorded request {i} (kind {}) does not validate: {e}",
                a.request.kind
            )
        })?;
        requests.push(cmd);
    }
    let fault_injection = requests
        .iter()
        .any(|c| matches!(c, RtCommand::InjectFault { .. }));
    let commander_id = rec.commands.first().map_or(0, |c| c.header.commander_id);
    let loop_cfg = loop_config(cfg, &robot, commander_id, fault_injection)?;

    let mut report = Report {
        states: rec.states.len() as u64,
        recorded_commands: rec.commands.len() as u64,
        applied_requests: rec.applied.len() as u64,
        requests: rec
            .applied
            .iter()
            .map(|a| (a.request.kind, a.state_sequence, a.in_cycle != 0))
            .collect(),
        ..Report::default()
    };
    let recorded = index_by_cycle(&rec.commands, |c| (c.header.hal_epoch, c.header.sequence));
    let state_index = index_by_cycle(&rec.states, |s| (s.header.hal_epoch, s.header.sequence));
    // the state index before whose iteration each request goes into the ring
    let mut push_at = Vec::with_capacity(rec.applied.len());
    for a in &rec.applied {
        let at = if a.state_sequence == 0 {
            Some(0)
        } else {
            state_index
                .get(&(a.hal_epoch, a.state_sequence))
                .map(|&i| if a.in_cycle != 0 { i } else { i + 1 })
        };
        push_at.push(at);
    }

    // Up to when no command is missing: the latest status sample whose `cycles` counter equals
    // the recorded commands published by its stamp.
    let mut publish: Vec<u64> = rec.commands.iter().map(|c| c.header.stamp_ns).collect();
    publish.sort_unstable();
    let evidence = rec
        .statuses
        .iter()
        .filter(|s| publish.partition_point(|&t| t <= s.stamp_ns) as u64 == s.cycles)
        .max_by_key(|s| s.stamp_ns)
        .copied();
    report.daemon_skipped_counter = evidence.map(|e| e.skipped_states);
    let complete_until_ns = evidence.map_or(0, |e| e.stamp_ns);

    // the replayable start: the first state of an epoch (sequence 1)
    let Some(start) = rec.states.iter().position(|s| s.header.sequence == 1) else {
        report.commands_not_compared = report.recorded_commands;
        report.history_end = Some(HistoryEnd {
            hal_epoch: rec.states.first().map_or(0, |s| s.header.hal_epoch),
            sequence: rec.states.first().map_or(0, |s| s.header.sequence),
            reason: "the recording does not start at a HAL epoch's first state (sequence 1): the daemon's state before its first recorded cycle is unknown (start the recording before the HAL)".into(),
        });
        return Ok(report);
    };

    let (channels, ends) = RtChannels::with_capacities(8192, 8192, 4096);
    let (_timing_rx, _telemetry_rx, mut ring, mut acks_rx) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);
    let shared = Arc::new(Shared::default());
    let ports = MemoryPorts::new(rec.states[start].header.stamp_ns);
    let mut rt = RtLoop::new(
        ports,
        robot,
        plugins,
        Arc::clone(&shared),
        channels,
        loop_cfg,
    );
    let names_of = |epoch: u64| -> Vec<String> {
        rec.joint_lists
            .iter()
            .find(|l| l.hal_epoch == epoch)
            .map(|l| {
                l.joints[..(l.joint_count as usize).min(l.joints.len())]
                    .iter()
                    .map(|j| decode_name(&j.name).to_string())
                    .collect()
            })
            .unwrap_or_default()
    };

    let mut next_request = 0usize;
    let mut prev: Option<(u64, u64)> = None;
    let mut joint_names: Vec<String> = Vec::new();
    let mut stop = false;
    let mut id = 1u64;
    let mut answered_epoch: Option<u64> = None;
    let mut after_skip = false;
    for i in start..rec.states.len() {
        let st = rec.states[i];
        let key = (st.header.hal_epoch, st.header.sequence);
        // the history: consecutive sequences within an epoch, a new epoch from its first
        if let Some((e, s)) = prev {
            let ok = if e == key.0 {
                key.1 == s + 1
            } else {
                key.1 == 1
            };
            if !ok {
                report.history_end = Some(HistoryEnd {
                    hal_epoch: e,
                    sequence: s,
                    reason: format!(
                        "the next recorded state is epoch {:016x} sequence {} (the monitor lost the states between)",
                        key.0, key.1
                    ),
                });
                break;
            }
        }
        if prev.is_none_or(|(e, _)| e != key.0) {
            let list = rec
                .joint_lists
                .iter()
                .find(|l| l.hal_epoch == key.0)
                .copied();
            rt_ports(&mut rt).set_joint_list(list);
            joint_names = names_of(key.0);
        }
        // the requests applied before this state's cycle, in the order the daemon applied them
        while next_request < requests.len() {
            match push_at[next_request] {
                Some(at) if at <= i => {
                    let a = &rec.applied[next_request];
                    if let RtCommand::InjectFault { kind, .. } = requests[next_request]
                        && (kind == fault_kind::RT_PANIC || kind == fault_kind::RT_STALL)
                    {
                        report.history_end = Some(HistoryEnd {
                            hal_epoch: key.0,
                            sequence: key.1,
                            reason: "an injected RT-thread panic/stall (a test of the daemon's supervision) ends what can be replayed".into(),
                        });
                        stop = true;
                        break;
                    }
                    let apply_at_s = if a.in_cycle != 0 {
                        a.request.apply_at_s
                    } else {
                        0.0
                    };
                    let item = ControlItem {
                        id,
                        cmd: requests[next_request],
                        apply_at_s,
                    };
                    id += 1;
                    if ring.push(item).is_err() {
                        anyhow::bail!("more than 4096 requests at one cycle");
                    }
                    next_request += 1;
                }
                Some(_) => break,
                None => {
                    let a = &rec.applied[next_request];
                    report.history_end = Some(HistoryEnd {
                        hal_epoch: a.hal_epoch,
                        sequence: a.state_sequence,
                        reason: "a recorded request applied at a state the recording lacks".into(),
                    });
                    stop = true;
                    break;
                }
            }
        }
        if stop {
            break;
        }
        let recorded_cmd = recorded.get(&key).map(|&c| rec.commands[c]);
        if recorded_cmd.is_none()
            && answered_epoch == Some(key.0)
            && st.header.stamp_ns < complete_until_ns
            && rec.states[i + 1..]
                .iter()
                .take_while(|s| s.header.hal_epoch == key.0)
                .any(|s| {
                    recorded
                        .get(&(s.header.hal_epoch, s.header.sequence))
                        .is_some_and(|&c| rec.commands[c].header.stamp_ns <= complete_until_ns)
                })
        {
            // skipped by the daemon: the loop never sees it (the next one comes with a gap)
            report.daemon_skipped.push(key.1);
            prev = Some(key);
            after_skip = true;
            continue;
        }
        if recorded_cmd.is_some() {
            answered_epoch = Some(key.0);
        }
        {
            let p = rt_ports(&mut rt);
            let taken_ns = recorded_cmd.map_or(st.header.stamp_ns, |c| c.header.stamp_ns);
            // After skipped states the daemon's thread was not waiting (it was late or
            // stalled: the HAL went on publishing) and found this state at once when it ran
            // again; no silence to watch meanwhile.
            let arrival_ns = if after_skip {
                p.now_ns()
            } else {
                st.header.stamp_ns.max(p.now_ns())
            };
            after_skip = false;
            p.offer_state(st, arrival_ns, taken_ns);
            p.take_command();
        }
        let mut iterations = 0;
        while rt_ports(&mut rt).state_pending() {
            rt.step();
            iterations += 1;
            anyhow::ensure!(
                iterations < 100_000,
                "the loop did not take state {} (epoch {:016x})",
                key.1,
                key.0
            );
        }
        while acks_rx.pop().is_ok() {}
        report.states_fed += 1;
        prev = Some(key);
        let produced = rt_ports(&mut rt).take_command();
        if let Some(c) = produced {
            report.commands_produced += 1;
            if keep_pairs {
                report.pairs.push((recorded_cmd, c));
            }
        }
        if recorded_cmd.is_some() && report.first_compared_sequence.is_none() {
            report.first_compared_sequence = Some(key.1);
        }
        match (recorded_cmd, produced) {
            (Some(r), Some(p)) => {
                report.cycles_compared += 1;
                if identical(&r, &p) {
                    report.cycles_identical += 1;
                    if report.first_divergence.is_none() {
                        report.identical_before_first_divergence += 1;
                    }
                } else {
                    report.cycles_diverged += 1;
                    if report.first_divergence.is_none() {
                        let d = first_difference(&r, &p);
                        report.first_divergence = Some(Divergence {
                            hal_epoch: key.0,
                            sequence: key.1,
                            joint_name: d
                                .as_ref()
                                .and_then(|d| d.joint)
                                .and_then(|j| joint_names.get(j).cloned()),
                            difference: d,
                            what: "the replayed command differs from the recorded one".into(),
                        });
                    }
                }
            }
            (Some(_), None) => {
                report.cycles_compared += 1;
                report.cycles_diverged += 1;
                if report.first_divergence.is_none() {
                    report.first_divergence = Some(Divergence {
                        hal_epoch: key.0,
                        sequence: key.1,
                        joint_name: None,
                        difference: None,
                        what: "the daemon answered this state, the replay did not".into(),
                    });
                }
            }
            (None, Some(_)) => {
                report.history_end = Some(HistoryEnd {
                    hal_epoch: key.0,
                    sequence: key.1,
                    reason: "the replay answered a state the recording has no command for (the daemon skipped it, or the monitor lost the command): what follows may rest on an input the recording lacks".into(),
                });
                break;
            }
            (None, None) => {}
        }
    }
    report.commands_not_compared = report.recorded_commands - report.cycles_compared;
    Ok(report)
}

fn rt_ports(rt: &mut RtLoop<MemoryPorts>) -> &mut MemoryPorts {
    rt.ports_mut()
}

/// The position of each of `items` by its cycle, `cycle(item)` = (HAL epoch, sequence).
fn index_by_cycle<T>(items: &[T], cycle: impl Fn(&T) -> (u64, u64)) -> HashMap<(u64, u64), usize> {
    items
        .iter()
        .enumerate()
        .map(|(i, x)| (cycle(x), i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::StatusCounters;
    use chiron_ipc_types::{JointList, RobotState, StateHeader, Zeroed};

    const PERIOD: u64 = 2_000_000;
    const EPOCH: u64 = 5;
    const T0: u64 = 1_000_000_000;

    fn cfg() -> DaemonConfig {
        DaemonConfig::parse(
            "plugins:\n  homing: {type: homing, autostart: true}\n",
            "t.yaml",
        )
        .unwrap()
    }

    fn joint_list(robot: &RobotDescription) -> JointList {
        JointList::new("", EPOCH, PERIOD, &robot.joints)
    }

    /// States 1..=n of a robot standing still, a little motion on every joint.
    fn states(n: u64, joints: usize) -> Vec<RobotState> {
        (1..=n)
            .map(|seq| {
                let mut s = RobotState::zeroed();
                s.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
                s.imu.linear_acceleration = [0.0, 0.0, 9.81];
                let stamp = T0 + seq * PERIOD;
                s.header = StateHeader::healthy(joints, EPOCH, seq, stamp, PERIOD);
                for (j, js) in s.joints[..joints].iter_mut().enumerate() {
                    js.position = 0.01 * (seq as f64 * 0.01 + j as f64).sin();
                    js.velocity = 0.001 * j as f64;
                }
                s
            })
            .collect()
    }

    /// What a daemon would have published for `states` (skipping those in `skip`): the same
    /// loop over the same ports, publishing 150 µs after each stamp.
    fn daemon_commands(states: &[RobotState], list: JointList, skip: &[u64]) -> Vec<JointCommand> {
        let cfg = cfg();
        let robot = RobotDescription::load(&cfg).unwrap();
        let plugins = build_plugins(&cfg, &robot).unwrap();
        let lc = loop_config(&cfg, &robot, 77, false).unwrap();
        let (channels, ends) = RtChannels::with_capacities(1024, 1024, 16);
        let (_t, _te, _ring, _a) = (ends.timing, ends.telemetry, ends.commands, ends.acks);
        let mut ports = MemoryPorts::new(states[0].header.stamp_ns);
        ports.set_joint_list(Some(list));
        let mut rt = RtLoop::new(
            ports,
            robot,
            plugins,
            Arc::new(Shared::default()),
            channels,
            lc,
        );
        let mut out = Vec::new();
        for s in states {
            if skip.contains(&s.header.sequence) {
                continue;
            }
            rt.ports_mut()
                .offer_state(*s, s.header.stamp_ns, s.header.stamp_ns + 150_000);
            while rt.ports_mut().state_pending() {
                rt.step();
            }
            out.extend(rt.ports_mut().take_command());
        }
        out
    }

    /// A recording of 60 cycles (the daemon skipped `skip`), with the daemon's status at the
    /// end when `status`.
    fn recording(skip: &[u64], status: bool) -> Recording {
        let robot = RobotDescription::load(&cfg()).unwrap();
        let list = joint_list(&robot);
        let states = states(60, robot.joints.len());
        let commands = daemon_commands(&states, list, skip);
        let statuses = if status {
            vec![StatusCounters {
                stamp_ns: T0 + 100 * PERIOD,
                cycles: commands.len() as u64,
                skipped_states: skip.len() as u64,
            }]
        } else {
            Vec::new()
        };
        Recording {
            states,
            commands,
            joint_lists: vec![list],
            statuses,
            ..Recording::default()
        }
    }

    #[test]
    fn a_complete_recording_replays_identically() {
        let rec = recording(&[], false);
        assert_eq!(rec.commands.len(), 60, "the daemon answered every state");
        let r = replay(&rec, &cfg(), false).unwrap();
        assert_eq!((r.cycles_compared, r.cycles_identical), (60, 60));
        assert!(r.ok() && r.history_end.is_none() && r.first_divergence.is_none());
        assert_eq!(r.commands_not_compared, 0);
        assert!(
            r.to_text(0.1)
                .contains("every compared cycle is identical byte for byte")
        );
    }

    #[test]
    fn a_changed_state_diverges_at_its_cycle_and_the_report_names_it() {
        let mut rec = recording(&[], false);
        // sequence 25: the torque the HAL reports applied (homing commands no torque, and the
        // final rate limiter starts from the applied one)
        rec.states[24].joints[3].applied_effort += 50.0;
        let r = replay(&rec, &cfg(), false).unwrap();
        assert!(!r.ok());
        let d = r.first_divergence.as_ref().expect("a divergence");
        assert_eq!(d.sequence, 25);
        assert_eq!(r.identical_before_first_divergence, 24);
        let x = d.difference.as_ref().expect("a field");
        assert_ne!(x.recorded, x.replayed);
        let text = r.to_text(0.1);
        assert!(text.contains("FIRST DIVERGENCE at cycle 25"), "{text}");
        assert!(text.contains(&format!("field {}", x.field)), "{text}");
        let j = r.to_json(0.1);
        assert_eq!(j["first_divergence"]["cycle"], 25);
        assert_eq!(j["ok"], false);
    }

    #[test]
    fn a_state_the_monitor_lost_ends_the_history_there() {
        let mut rec = recording(&[], false);
        rec.states.remove(29); // sequence 30
        let r = replay(&rec, &cfg(), false).unwrap();
        let h = r.history_end.as_ref().expect("history ends");
        assert_eq!(h.sequence, 29, "{h:?}");
        assert_eq!(r.cycles_compared, 29);
        assert!(r.ok(), "what was compared is identical");
        assert_eq!(r.commands_not_compared, 31);
    }

    #[test]
    fn a_missing_command_without_the_daemons_evidence_ends_the_history() {
        let mut rec = recording(&[], false);
        rec.commands.retain(|c| c.header.sequence != 40);
        let r = replay(&rec, &cfg(), false).unwrap();
        assert_eq!(r.history_end.as_ref().map(|h| h.sequence), Some(40));
        assert_eq!(r.cycles_compared, 39);
        assert!(r.daemon_skipped.is_empty());
    }

    #[test]
    fn states_the_daemon_skipped_are_not_fed_when_its_counters_show_no_command_lost() {
        let rec = recording(&[30, 31, 45], true);
        assert_eq!(rec.commands.len(), 57);
        let r = replay(&rec, &cfg(), false).unwrap();
        assert_eq!(r.daemon_skipped, vec![30, 31, 45]);
        assert_eq!(r.daemon_skipped_counter, Some(3));
        assert_eq!(
            (r.cycles_compared, r.cycles_identical),
            (57, 57),
            "{:?}",
            r.first_divergence
        );
        assert!(r.history_end.is_none());
        // fed anyway (as if the monitor had lost those commands), the loop would not produce
        // the recorded commands: the skip matters
        let mut fed = recording(&[30, 31, 45], false);
        fed.statuses.clear();
        let r = replay(&fed, &cfg(), false).unwrap();
        assert_eq!(r.history_end.as_ref().map(|h| h.sequence), Some(30));
    }

    #[test]
    fn a_configuration_with_other_plugins_than_the_daemon_ran_is_refused() {
        let mut rec = recording(&[], false);
        rec.plugin_names = Some(vec!["homing".into(), "impedance_control".into()]);
        let e = replay(&rec, &cfg(), false)
            .expect_err("refused")
            .to_string();
        assert!(e.contains("not the configuration chirond ran"), "{e}");
        rec.plugin_names = Some(vec!["homing".into()]);
        assert!(replay(&rec, &cfg(), false).unwrap().ok());
    }

    #[test]
    fn a_recording_that_starts_mid_epoch_compares_nothing() {
        let mut rec = recording(&[], false);
        rec.states.drain(..10);
        let r = replay(&rec, &cfg(), false).unwrap();
        assert_eq!(r.cycles_compared, 0);
        assert!(!r.ok());
        assert!(r.history_end.unwrap().reason.contains("sequence 1"));
    }

    #[test]
    fn the_recorded_clock_drives_the_loop() {
        // the replayed command carries the recorded publish stamp: the clock is the recording's
        let rec = recording(&[], false);
        let r = replay(&rec, &cfg(), true).unwrap();
        let (recorded, new) = r.pairs[10];
        assert_eq!(
            new.header.stamp_ns,
            rec.states[10].header.stamp_ns + 150_000
        );
        assert_eq!(recorded.unwrap().header.stamp_ns, new.header.stamp_ns);
    }
}
