//! Unit tests of the whole RT cycle over fake ports and a fake clock: the HAL is a queue of
//! samples with arrival times, time moves only when the loop sleeps or waits, so watchdog
//! timing is exact to the nanosecond. The plugins are probes ([`super::plugins::tests`]).

use super::plugins::tests::{ProbeCtl, probe};
use super::*;
use crate::config::DaemonConfig;
use crate::plugin::CycleInput;
use chiron_ipc_types::{JointInfo, JointMode};
use std::sync::atomic::Ordering::Relaxed;

const PERIOD: u64 = 2_000_000;

/// The HAL side and the clock.
pub(super) struct FakePorts {
    /// The fake clock, ns.
    now: u64,
    /// The next sample and when it arrives, ns.
    incoming: Option<(u64, RobotState)>,
    /// A joint list published and not yet taken.
    list: Option<JointList>,
    /// Every command published.
    sent: Vec<JointCommand>,
    /// A wait that times out ends this much late (a machine stall froze the daemon), ns.
    oversleep_ns: u64,
    /// Publishing a command takes this long (a stall between stamping and publishing), ns.
    publish_delay_ns: u64,
}

impl LoopPorts for FakePorts {
    fn now_ns(&self) -> u64 {
        self.now
    }
    fn sleep_until(&mut self, t_ns: u64) {
        self.now = self.now.max(t_ns);
    }
    fn take_newest_state(&mut self, state: &mut RobotState) -> bool {
        match self.incoming {
            Some((at, s)) if at <= self.now => {
                *state = s;
                self.incoming = None;
                true
            }
            _ => false,
        }
    }
    fn take_joint_list(&mut self, list: &mut JointList) {
        if let Some(l) = self.list.take() {
            *list = l;
        }
    }
    fn wait_state_event(&mut self, timeout: Duration) {
        let end = self.now + timeout.as_nanos() as u64;
        self.now = match self.incoming {
            Some((at, _)) if at <= end => self.now.max(at),
            _ => end + self.oversleep_ns,
        };
    }
    fn clear_state_event(&mut self) {}
    fn publish_command(&mut self, command: &JointCommand) {
        self.sent.push(*command);
        self.now += self.publish_delay_ns;
    }
}

struct Rig {
    rt: RtLoop<FakePorts>,
    shared: Arc<Shared>,
    requests: rtrb::Producer<ControlItem>,
    acks: rtrb::Consumer<RtAck>,
    joints: Vec<JointInfo>,
    epoch: u64,
    probes: Vec<Arc<ProbeCtl>>,
}

fn loop_config() -> LoopConfig {
    LoopConfig {
        period_ns: PERIOD,
        hal_lost_periods: 5,
        commander_id: 99,
        ..LoopConfig::default()
    }
}

/// A loop over fake ports with probe plugins `(name, autostart)`, the HAL's joint list
/// published (epoch 7, in the model's order) and the clock at 1 s.
fn rig(cfg: LoopConfig, plugins: &[(&str, bool)]) -> Rig {
    let dc = DaemonConfig::parse("plugins: {}\n", "t.yaml").unwrap();
    let robot = RobotDescription::load(&dc).unwrap();
    let joints = robot.joints.clone();
    let (slots, probes): (Vec<_>, Vec<_>) = plugins.iter().map(|&(n, a)| probe(n, a)).unzip();
    let (channels, ends) = RtChannels::with_capacities(1 << 16, 1 << 16, 64);
    let (_timing_rx, _telemetry_rx, requests, acks) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);
    let shared = Arc::new(Shared::default());
    let ports = FakePorts {
        now: 1_000_000_000,
        incoming: None,
        list: None,
        sent: Vec::new(),
        oversleep_ns: 0,
        publish_delay_ns: 0,
    };
    let rt = RtLoop::new(ports, robot, slots, Arc::clone(&shared), channels, cfg);
    let mut rig = Rig {
        rt,
        shared,
        requests,
        acks,
        joints,
        epoch: 7,
        probes,
    };
    rig.publish_list(7, None);
    rig
}

impl Rig {
    /// Publishes the joint list of `epoch`, with HAL joint `rename` (if any) renamed.
    fn publish_list(&mut self, epoch: u64, rename: Option<usize>) {
        let mut list = JointList::new("", epoch, PERIOD, &self.joints);
        if let Some(h) = rename {
            let j = &self.joints[h];
            list.joints[h] =
                JointInfo::new("no_such_joint", j.position_min, j.position_max, 1.0, 1.0).unwrap();
        }
        self.rt.ports.list = Some(list);
    }

    /// A healthy sample `seq` of the current epoch, stamped now, due in a period.
    fn state(&self, seq: u64) -> RobotState {
        let mut s = RobotState::zeroed();
        s.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
        s.imu.linear_acceleration = [0.0, 0.0, 9.81];
        let now = self.rt.ports.now;
        s.header =
            chiron_ipc_types::StateHeader::healthy(self.joints.len(), self.epoch, seq, now, PERIOD);
        s
    }

    /// Delivers `state` now, runs one iteration and returns the command answering it.
    fn send_state(&mut self, state: RobotState) -> Option<JointCommand> {
        let before = self.rt.ports.sent.len();
        let now = self.rt.ports.now;
        self.rt.ports.incoming = Some((now, state));
        self.rt.step();
        assert!(
            self.rt.ports.sent.len() <= before + 1,
            "one command per state at most"
        );
        let c = self.rt.ports.sent.get(before).copied();
        if let Some(c) = c {
            assert_eq!(c.header.sequence, state.header.sequence);
            assert_eq!(c.header.hal_epoch, state.header.hal_epoch);
        }
        // the HAL's next period
        self.rt.ports.now = now + PERIOD;
        c
    }

    /// A healthy sample `seq`, answered or not.
    fn send(&mut self, seq: u64) -> Option<JointCommand> {
        let s = self.state(seq);
        self.send_state(s)
    }

    fn request(&mut self, id: u64, cmd: RtCommand, apply_at_s: f64) {
        self.requests
            .push(ControlItem {
                id,
                cmd,
                apply_at_s,
            })
            .unwrap();
    }

    fn acks(&mut self) -> Vec<RtAck> {
        let mut v = Vec::new();
        while let Ok(a) = self.acks.pop() {
            v.push(a);
        }
        v
    }

    fn states(&self) -> Vec<PluginState> {
        self.rt.plugin_states().map(|(_, s)| s).collect()
    }
}

fn probe_commands(c: &JointCommand) -> bool {
    // the probe's torque of 1 N·m on model joint 0 (= HAL joint 0 here)
    c.joints[0].mode == JointMode::Torque as u32 && c.joints[0].tau_ff == 1.0
}

#[test]
fn the_first_sample_of_an_epoch_starts_the_autostart_plugins_and_is_answered() {
    let mut r = rig(loop_config(), &[("a", true), ("b", false)]);
    let c = r.send(1).expect("answered");
    assert!(probe_commands(&c), "{:?}", c.joints[0]);
    assert_eq!(c.header.commander_id, 99);
    assert_eq!(r.states(), vec![PluginState::Running, PluginState::Stopped]);
    assert_eq!(r.shared.loop_state(), LoopState::Running);
    assert_eq!(r.shared.hal_epoch.load(Relaxed), 7);
    assert_eq!(r.shared.cycles.load(Relaxed), 1);
    assert_eq!(r.rt.hold_cause(), HoldCause::None);
}

#[test]
fn epoch_flip_reinitialises_and_serves_the_new_hal_from_its_first_sample() {
    let mut r = rig(loop_config(), &[("a", true)]);
    for seq in 1..=10 {
        r.send(seq).unwrap();
    }
    assert_eq!(
        r.probes[0].resets.load(Relaxed),
        1,
        "the first epoch resets too"
    );
    // a new HAL starts at sequence 1 (lower than the old one's 10): a new epoch, not old
    r.epoch = 8;
    r.publish_list(8, None);
    let c = r.send(1).expect("the new HAL's first sample is answered");
    assert_eq!(c.header.hal_epoch, 8);
    assert!(probe_commands(&c), "the autostart plugin restarted");
    let p = &r.probes[0];
    assert_eq!(
        (
            p.resets.load(Relaxed),
            p.stops.load(Relaxed),
            p.starts.load(Relaxed)
        ),
        (2, 1, 2)
    );
    assert_eq!(r.shared.hal_epochs_seen.load(Relaxed), 2);
    assert_eq!(r.shared.skipped_states.load(Relaxed), 0);
    r.send(2).expect("and its next");
}

#[test]
fn a_new_epoch_without_its_joint_list_is_not_answered_until_the_list_comes() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    r.epoch = 8;
    assert!(
        r.send(1).is_none(),
        "not mapped: no answer (the HAL keeps its own hold)"
    );
    r.publish_list(8, None);
    assert!(r.send(2).is_some());
}

#[test]
fn duplicate_and_old_samples_are_never_answered_and_gaps_are_counted() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(5).unwrap();
    assert!(r.send(5).is_none(), "a repeated sample");
    assert!(r.send(3).is_none(), "an old sample");
    assert_eq!(r.shared.cycles.load(Relaxed), 1);
    r.send(6).unwrap();
    assert_eq!(r.shared.skipped_states.load(Relaxed), 0);
    r.send(10).unwrap();
    assert_eq!(
        r.shared.skipped_states.load(Relaxed),
        3,
        "7, 8, 9 never seen"
    );
    assert_eq!(
        r.shared.deadline_misses.load(Relaxed),
        3,
        "each an unanswered state"
    );
    assert_eq!(
        r.rt.hold_cause(),
        HoldCause::None,
        "a short gap is no stall"
    );
    assert_eq!(r.states(), vec![PluginState::Running]);
}

#[test]
fn a_gap_of_stall_cycles_while_plugins_run_is_a_stall_the_daemon_holds_on() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    r.send(2).unwrap();
    // 7 states missed: one short of stall_cycles = 8
    assert!(probe_commands(&r.send(10).unwrap()));
    assert_eq!(r.rt.hold_cause(), HoldCause::None);
    // 8 missed: the HAL held the robot meanwhile
    let c = r.send(19).unwrap();
    assert_eq!(r.rt.hold_cause(), HoldCause::HalTookOver);
    assert!(!probe_commands(&c), "the hold commands");
    assert_eq!(r.states(), vec![PluginState::Stopped]);
    assert_eq!(r.shared.loop_state(), LoopState::Hold);
}

#[test]
fn hal_lost_exactly_one_ns_after_hal_lost_periods_of_silence() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    let last = r.rt.ports.now - PERIOD; // when sample 1 was taken
    // a sample 5 periods (the bound) late: not lost
    let s = r.state(2);
    r.rt.ports.incoming = Some((last + 5 * PERIOD, s));
    r.rt.step();
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 0);
    assert_eq!(r.rt.ports.now, last + 5 * PERIOD, "woken by the sample");
    assert_eq!(r.rt.ports.sent.len(), 2);
    // then silence: the wait ends 5 periods + 1 ns after the last sample, and the HAL is lost
    let last = r.rt.ports.now;
    r.rt.step();
    assert_eq!(r.rt.ports.now, last + 5 * PERIOD + 1);
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 1);
    assert_eq!(r.shared.last_hal_silence_ns.load(Relaxed), 5 * PERIOD + 1);
    assert_eq!(r.shared.loop_state(), LoopState::HalLost);
    assert_eq!(r.states(), vec![PluginState::Stopped]);
    assert_eq!(r.rt.hold_cause(), HoldCause::HalLost);
    // silence goes on: lost once, and the loop waits at most 50 ms without a HAL
    let t = r.rt.ports.now;
    r.rt.step();
    assert_eq!(r.rt.ports.now, t + 50_000_000);
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 1);
    // the same HAL back: answered by the hold, nothing resumes by itself
    let c = r.send(3).expect("answered");
    assert!(!probe_commands(&c));
    assert_eq!(r.rt.hold_cause(), HoldCause::HalLost);
    assert_eq!(r.states(), vec![PluginState::Stopped]);
    assert!(c.joints[..r.joints.len()].iter().all(|sp| sp.is_valid()));
}

#[test]
fn states_skipped_before_the_first_answer_are_no_deadline_misses() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.rt.ports.list = None;
    assert!(r.send(1).is_none(), "not mapped yet: no answer");
    r.publish_list(7, None);
    // 2..9 were never seen: the HAL counts them before its first command, so does the daemon
    r.send(10).expect("answered once mapped");
    assert_eq!(r.shared.skipped_states.load(Relaxed), 8);
    assert_eq!(r.shared.deadline_misses.load(Relaxed), 0);
    assert_eq!(
        r.rt.hold_cause(),
        HoldCause::None,
        "no stall before commanding"
    );
    // after the first answer a skipped state is a miss
    r.send(12).unwrap();
    assert_eq!(r.shared.skipped_states.load(Relaxed), 9);
    assert_eq!(r.shared.deadline_misses.load(Relaxed), 1);
}

#[test]
fn a_command_stamped_in_time_but_published_late_is_no_miss_only_a_late_stamp_is() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    // stalled past the HAL's next check between stamp and publish: the HAL sees it as a late
    // arrival (hal/src/timeout.rs), no miss: both sides judge the stamp, which both see
    r.rt.ports.publish_delay_ns = 2 * PERIOD + 1;
    let c = r.send(2).unwrap();
    assert!(c.header.stamp_ns <= r.state(2).header.deadline_ns);
    assert_eq!(r.shared.deadline_misses.load(Relaxed), 0);
    // a state whose deadline had passed when the daemon woke: stamped late, a miss
    r.rt.ports.publish_delay_ns = 0;
    let mut late = r.state(3);
    late.header.deadline_ns = r.rt.ports.now - 1;
    let c = r.send_state(late).unwrap();
    assert!(c.header.stamp_ns > late.header.deadline_ns);
    assert_eq!(r.shared.deadline_misses.load(Relaxed), 1);
}

/// A rig that served state 1 and then froze with the whole machine: its next wait ended
/// 25 ms late, before the HAL (frozen too) could publish. Returns the rig, the time state 1
/// was due at and the time the daemon woke at (ns).
fn frozen_after_one_state() -> (Rig, u64, u64) {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    let last = r.rt.ports.now - PERIOD;
    r.rt.ports.oversleep_ns = 25_000_000;
    r.rt.step();
    (r, last, last + 5 * PERIOD + 1 + 25_000_000)
}

#[test]
fn a_machine_stall_that_froze_the_daemon_too_does_not_lose_a_live_hal() {
    let (mut r, _, woke) = frozen_after_one_state();
    assert_eq!(r.rt.ports.now, woke);
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 0, "one more period");
    // the HAL publishes right after the stall: served as usual
    r.rt.ports.oversleep_ns = 0;
    let s = r.state(2);
    r.rt.ports.incoming = Some((woke + 50_000, s));
    r.rt.step();
    assert_eq!(r.rt.ports.sent.len(), 2, "answered");
    assert!(probe_commands(&r.rt.ports.sent[1]));
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 0);
    assert_eq!(r.rt.hold_cause(), HoldCause::None);
}

#[test]
fn a_dead_hal_seen_by_a_late_daemon_is_lost_one_period_after_it_woke() {
    let (mut r, last, woke) = frozen_after_one_state();
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 0);
    // still late, but the grace is given once: lost at the end of it
    r.rt.step();
    assert_eq!(r.rt.ports.now, woke + PERIOD + 1 + 25_000_000);
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 1);
    assert_eq!(
        r.shared.last_hal_silence_ns.load(Relaxed),
        r.rt.ports.now - last,
        "the whole silence is reported"
    );
    assert_eq!(r.rt.hold_cause(), HoldCause::HalLost);
    // on time, the grace period's end is exactly 1 ns past it
    let (mut r, _, woke) = frozen_after_one_state();
    r.rt.ports.oversleep_ns = 0;
    r.rt.step();
    assert_eq!(r.rt.ports.now, woke + PERIOD + 1);
    assert_eq!(r.shared.hal_lost_events.load(Relaxed), 1);
}

#[test]
fn a_lockstep_hal_is_lost_only_after_the_lockstep_silence() {
    let mut r = rig(loop_config(), &[("a", true)]);
    let mut s = r.state(1);
    s.header.flags |= state_flags::LOCKSTEP;
    r.send_state(s).unwrap();
    let last = r.rt.ports.now - PERIOD;
    // each wait ends after 100 ms at the latest; the HAL is lost on the wake past 500 ms
    for _ in 0..10 {
        if r.shared.hal_lost_events.load(Relaxed) > 0 {
            break;
        }
        r.rt.step();
    }
    assert_eq!(r.rt.ports.now, last + 500_000_001);
    assert_eq!(r.shared.last_hal_silence_ns.load(Relaxed), 500_000_001);
}

#[test]
fn overrun_escalation_holds_on_the_first_miss_past_the_limit() {
    let mut cfg = loop_config();
    cfg.overrun_limit = 3;
    cfg.overrun_window = 100;
    let mut r = rig(cfg, &[("a", true)]);
    r.send(1).unwrap();
    for seq in 2..=5 {
        let mut s = r.state(seq);
        s.header.deadline_ns = s.header.stamp_ns - 1; // every command is late
        assert_eq!(
            r.rt.hold_cause(),
            HoldCause::None,
            "before late command {seq}"
        );
        r.send_state(s).unwrap();
    }
    assert_eq!(r.shared.deadline_misses.load(Relaxed), 4);
    assert_eq!(r.rt.hold_cause(), HoldCause::OverrunEscalation);
    assert_eq!(r.states(), vec![PluginState::Stopped]);
    // the next command is the hold's, and it stays until a request
    assert!(!probe_commands(&r.send(6).unwrap()));
    assert!(!probe_commands(&r.send(7).unwrap()));
    assert_eq!(r.rt.hold_cause(), HoldCause::OverrunEscalation);
    // a start within the window: the misses of this window and the last still count, so the
    // plugin runs one cycle and the escalation holds again at once
    r.request(1, RtCommand::Start(0), 0.0);
    assert!(probe_commands(&r.send(8).unwrap()));
    assert_eq!(r.rt.hold_cause(), HoldCause::OverrunEscalation);
    // two windows later they are forgotten: a start runs on
    for seq in 9..=210 {
        r.send(seq).unwrap();
    }
    r.request(2, RtCommand::Start(0), 0.0);
    assert!(probe_commands(&r.send(211).unwrap()));
    assert!(probe_commands(&r.send(212).unwrap()));
    assert_eq!(r.rt.hold_cause(), HoldCause::None);
}

#[test]
fn scheduled_requests_apply_in_the_cycle_of_their_hal_time() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    // stop at HAL time 0.020 s = sample 10; a start of a missing plugin at 0.030 s
    r.request(1, RtCommand::Stop(0), 0.020);
    r.request(2, RtCommand::Start(5), 0.030);
    for seq in 2..=9 {
        assert!(
            probe_commands(&r.send(seq).unwrap()),
            "{seq}: still running"
        );
    }
    assert!(r.acks().is_empty(), "waiting for their time");
    let c = r.send(10).unwrap();
    assert!(
        !probe_commands(&c),
        "the stop applied before sample 10's plugins ran"
    );
    let acks = r.acks();
    assert_eq!(acks.len(), 1);
    let a = acks[0];
    assert_eq!(
        (a.id, a.result, a.state_sequence, a.hal_epoch, a.in_cycle),
        (1, Ok(()), 10, 7, true)
    );
    assert!((a.applied_at_s - 0.020).abs() < 1e-12);
    assert_eq!(r.rt.hold_cause(), HoldCause::LastPluginStopped);
    for seq in 11..=15 {
        r.send(seq).unwrap();
    }
    let acks = r.acks();
    assert_eq!(acks.len(), 1);
    assert_eq!(
        (
            acks[0].id,
            acks[0].result,
            acks[0].state_sequence,
            acks[0].in_cycle
        ),
        (2, Err("no such plugin"), 0, false),
        "refused at its time, with no applied state"
    );
}

#[test]
fn an_immediate_request_is_applied_between_cycles_after_the_last_answered_state() {
    let mut r = rig(loop_config(), &[("a", false)]);
    for seq in 1..=4 {
        assert!(!probe_commands(&r.send(seq).unwrap()));
    }
    r.request(1, RtCommand::Start(0), 0.0);
    assert!(
        probe_commands(&r.send(5).unwrap()),
        "the next cycle runs it"
    );
    let a = r.acks()[0];
    assert_eq!(
        (a.id, a.result, a.state_sequence, a.in_cycle),
        (1, Ok(()), 4, false)
    );
    assert!((a.applied_at_s - 0.008).abs() < 1e-12);
}

#[test]
fn a_new_hal_refuses_the_requests_scheduled_on_the_old_ones_clock() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    r.request(1, RtCommand::Stop(0), 5.0);
    r.send(2).unwrap();
    r.epoch = 8;
    r.publish_list(8, None);
    r.send(1).unwrap();
    let a = r.acks();
    assert_eq!(a.len(), 1);
    assert_eq!(
        (a[0].id, a[0].result),
        (1, Err("a new HAL started before the request's time"))
    );
    assert_eq!(r.states(), vec![PluginState::Running]);
}

#[test]
fn a_full_schedule_refuses_the_extra_request() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    for id in 0..MAX_SCHEDULED as u64 {
        r.requests
            .push(ControlItem {
                id,
                cmd: RtCommand::Reset,
                apply_at_s: 100.0,
            })
            .unwrap();
        // one at a time: the request ring is smaller than the schedule
        r.send(2 + id).unwrap();
    }
    assert!(r.acks().is_empty());
    r.request(999, RtCommand::Reset, 100.0);
    r.send(1000).unwrap();
    let a = r.acks();
    assert_eq!(
        (a[0].id, a[0].result),
        (999, Err("too many scheduled requests"))
    );
}

#[test]
fn a_joint_map_fault_answers_with_safe_commands_until_a_matching_hal() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.publish_list(7, Some(3));
    let c = r.send(1).expect("answered, with safe commands");
    assert_eq!(r.shared.map_error.load(Relaxed), (1u64 << 32) | 3);
    assert_eq!(r.shared.loop_state(), LoopState::Fault);
    let n = r.joints.len();
    assert!(
        c.joints[..n]
            .iter()
            .all(|sp| command::same_setpoint(sp, &safe_setpoint(20.0))),
        "every joint damped"
    );
    assert_eq!(r.states(), vec![PluginState::Stopped], "no plugin started");
    assert_eq!(r.probes[0].starts.load(Relaxed), 0);
    // NaN samples of that HAL: counted as rejected, still safe commands
    let mut s = r.state(2);
    s.joints[0].position = f64::NAN;
    r.send_state(s).unwrap();
    assert_eq!(r.shared.rejected_states.load(Relaxed), 1);
    // a matching HAL (new epoch) clears the fault
    r.epoch = 8;
    r.publish_list(8, None);
    assert!(probe_commands(&r.send(1).unwrap()));
    assert_eq!(r.shared.map_error.load(Relaxed), 0);
    assert_eq!(r.shared.loop_state(), LoopState::Running);
}

#[test]
fn a_missing_model_joint_is_a_map_fault_with_its_model_index() {
    let mut r = rig(loop_config(), &[]);
    let n = r.joints.len() - 1;
    let list = JointList::new("", 7, 0, &r.joints[..n]);
    r.rt.ports.list = Some(list);
    let mut s = r.state(1);
    s.header.joint_count = n as u32;
    let c = r.send_state(s).unwrap();
    assert_eq!(r.shared.map_error.load(Relaxed), (2u64 << 32) | n as u64);
    assert_eq!(c.header.joint_count, n as u32);
}

#[test]
fn a_nan_sample_holds_at_the_last_posture_and_one_before_any_posture_is_not_answered() {
    let mut r = rig(loop_config(), &[("a", true)]);
    let mut s = r.state(1);
    s.imu.angular_velocity[1] = f64::INFINITY;
    assert!(
        r.send_state(s).is_none(),
        "nothing to hold yet: the HAL keeps its hold"
    );
    assert_eq!(r.shared.rejected_states.load(Relaxed), 1);
    r.send(2).unwrap();
    let mut s = r.state(3);
    s.joints[2].velocity = f64::NAN;
    let c = r.send_state(s).expect("answered by the hold");
    assert_eq!(r.rt.hold_cause(), HoldCause::NonFiniteState);
    assert!(!probe_commands(&c));
    assert!(c.joints[..r.joints.len()].iter().all(|sp| sp.is_valid()));
    // a valid sample again: still held until a request
    r.send(4).unwrap();
    assert_eq!(r.rt.hold_cause(), HoldCause::NonFiniteState);
    assert_eq!(r.states(), vec![PluginState::Stopped]);
}

#[test]
fn a_stale_joint_faults_a_running_plugin_and_delays_a_start() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    let mut s = r.state(2);
    s.joints[4].status |= joint_status::STALE;
    r.send_state(s).unwrap();
    assert_eq!(r.rt.hold_cause(), HoldCause::JointStale);
    assert_eq!(r.shared.hold_joint.load(Relaxed), 4);
    assert_eq!(r.states(), vec![PluginState::Stopped]);
    // while the joint stays stale a start is refused, with its static reason
    let mut s = r.state(3);
    s.joints[4].status |= joint_status::STALE;
    r.send_state(s).unwrap();
    r.request(1, RtCommand::Start(0), 0.0);
    let mut s = r.state(4);
    s.joints[4].status |= joint_status::FAULT;
    r.send_state(s).unwrap();
    let a = r.acks();
    assert_eq!(a[0].id, 1);
    assert!(a[0].result.unwrap_err().contains("FAULT or STALE"));
    // fresh again: a start is accepted and the plugin runs
    r.send(5).unwrap();
    r.request(2, RtCommand::Start(0), 0.0);
    assert!(probe_commands(&r.send(6).unwrap()));
}

#[test]
fn an_autostart_plugin_waits_for_healthy_joints() {
    let mut r = rig(loop_config(), &[("a", true)]);
    for seq in 1..=3 {
        let mut s = r.state(seq);
        s.joints[0].status |= joint_status::STALE;
        assert!(!probe_commands(&r.send_state(s).unwrap()));
    }
    assert_eq!(
        r.rt.hold_cause(),
        HoldCause::Idle,
        "an idle hold, no fault latched"
    );
    assert!(
        probe_commands(&r.send(4).unwrap()),
        "started on the first healthy sample"
    );
}

#[test]
fn a_failing_or_tripping_plugin_stops_every_plugin_and_the_daemon_holds() {
    for (fail, cause) in [
        (2, HoldCause::ControllerError),
        (3, HoldCause::AttitudeTrip),
    ] {
        let mut r = rig(loop_config(), &[("a", true), ("b", true)]);
        r.send(1).unwrap();
        r.probes[1].fail.store(fail, Relaxed);
        r.send(2).unwrap();
        assert_eq!(r.rt.hold_cause(), cause);
        assert_eq!(r.states(), vec![PluginState::Stopped, PluginState::Failed]);
        assert_eq!(r.shared.safety_trips.load(Relaxed), (fail == 3) as u64);
    }
}

#[test]
fn stopping_the_last_plugin_holds_and_a_reset_restarts_the_autostart_ones() {
    let mut r = rig(loop_config(), &[("a", true), ("b", false)]);
    r.send(1).unwrap();
    r.request(1, RtCommand::Start(1), 0.0);
    r.send(2).unwrap();
    r.request(2, RtCommand::Stop(0), 0.0);
    assert!(probe_commands(&r.send(3).unwrap()), "b still runs");
    assert_eq!(r.rt.hold_cause(), HoldCause::None);
    r.request(3, RtCommand::Stop(1), 0.0);
    assert!(!probe_commands(&r.send(4).unwrap()));
    assert_eq!(r.rt.hold_cause(), HoldCause::LastPluginStopped);
    r.request(4, RtCommand::Reset, 0.0);
    assert!(probe_commands(&r.send(5).unwrap()));
    assert_eq!(r.states(), vec![PluginState::Running, PluginState::Stopped]);
    r.request(5, RtCommand::Stop(9), 0.0);
    r.request(6, RtCommand::InjectFault { kind: 1, cycles: 1 }, 0.0);
    r.send(6).unwrap();
    let a = r.acks();
    let results: Vec<_> = a.iter().map(|a| (a.id, a.result.is_ok())).collect();
    assert_eq!(
        results,
        vec![
            (1, true),
            (2, true),
            (3, true),
            (4, true),
            (5, false),
            (6, false)
        ]
    );
}

#[test]
fn the_hal_in_damping_while_the_daemon_commands_is_a_takeover() {
    let mut r = rig(loop_config(), &[("a", true)]);
    r.send(1).unwrap();
    let mut s = r.state(2);
    s.header.hal_mode = HalMode::Damp as u32;
    r.send_state(s).unwrap();
    assert_eq!(r.rt.hold_cause(), HoldCause::HalTookOver);
}

// ---- expiring drive commands (RtCommand::DriveFor) ------------------------------------------

/// What a [`DriveLog`] saw: the drive command it holds, and (HAL time, drive) of every cycle.
#[derive(Default)]
struct DriveSeen {
    drive: [f64; 3],
    cycles: Vec<(f64, [f64; 3])>,
}

/// A plugin that takes drive requests and logs the drive command in force at every cycle.
struct DriveLog(Arc<std::sync::Mutex<DriveSeen>>);

impl crate::plugin::Plugin for DriveLog {
    fn kind(&self) -> &'static str {
        "drive_log"
    }
    fn start(&mut self, _: &CycleInput, _: &mut Dynamics) -> Result<(), &'static str> {
        Ok(())
    }
    fn run(
        &mut self,
        input: &CycleInput,
        _: &mut Dynamics,
        _: &mut [JointSetpoint],
    ) -> Result<(), crate::plugin::RunError> {
        let mut s = self.0.lock().unwrap();
        let d = s.drive;
        s.cycles.push((input.time_s, d));
        Ok(())
    }
    fn handle(
        &mut self,
        request: &crate::plugin::PluginRequest,
    ) -> Option<Result<(), &'static str>> {
        match *request {
            crate::plugin::PluginRequest::SetDrive { values } => {
                self.0.lock().unwrap().drive = values;
                Some(Ok(()))
            }
            _ => None,
        }
    }
}

/// A rig whose one (autostart) plugin is a [`DriveLog`]; states 1..=10 answered (HAL time
/// 0.002 · sequence).
fn drive_rig() -> (Rig, Arc<std::sync::Mutex<DriveSeen>>) {
    let mut r = rig(loop_config(), &[]);
    let seen = Arc::new(std::sync::Mutex::new(DriveSeen::default()));
    r.rt.plugins = PluginHost::new(vec![PluginSlot {
        name: "drive".into(),
        plugin: Box::new(DriveLog(Arc::clone(&seen))),
        state: PluginState::Stopped,
        want_running: true,
        autostart: true,
    }]);
    for seq in 1..=10 {
        r.send(seq).unwrap();
    }
    (r, seen)
}

/// The drive command the plugin held in the cycle of state `seq`.
fn drive_at(seen: &std::sync::Mutex<DriveSeen>, seq: u64) -> [f64; 3] {
    let s = seen.lock().unwrap();
    let t = seq as f64 * 0.002;
    s.cycles
        .iter()
        .find(|(at, _)| (at - t).abs() < 1e-9)
        .unwrap_or_else(|| panic!("no cycle at state {seq}"))
        .1
}

const GO: [f64; 3] = [0.3, 0.0, 0.1];

/// A drive request at [`GO`] valid for `valid_for_s` (s of HAL time).
fn drive_for(valid_for_s: f64) -> RtCommand {
    RtCommand::DriveFor {
        values: GO,
        valid_for_s,
    }
}

#[test]
fn an_expiring_drive_becomes_zero_exactly_at_the_hal_time_it_applied_at_plus_its_validity() {
    let (mut r, seen) = drive_rig();
    // applied between cycles, after state 10 (HAL time 0.020 s), valid for 0.1 s
    r.request(1, drive_for(0.1), 0.0);
    for seq in 11..=70 {
        r.send(seq).unwrap();
    }
    let a = r.acks();
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].result, Ok(()));
    assert_eq!(a[0].applied_at_s, 0.020);
    // states 11 (0.022 s) .. 59 (0.118 s) drive; state 60 (0.120 s = 0.020 + 0.1) is the
    // first computed with 0
    assert_eq!(drive_at(&seen, 11), GO);
    assert_eq!(drive_at(&seen, 59), GO);
    assert_eq!(drive_at(&seen, 60), [0.0; 3]);
    assert_eq!(drive_at(&seen, 70), [0.0; 3]);
    assert_eq!(r.shared.drive_expiries.load(Relaxed), 1);
    assert_eq!(r.rt.drive_expires_at_s, None);

    // scheduled: applied in the cycle of its HAL time (state 80, 0.160 s), so it ends at
    // state 80 + 0.05 s / 2 ms = 105
    r.request(2, drive_for(0.05), 0.160);
    for seq in 71..=110 {
        r.send(seq).unwrap();
    }
    assert_eq!(drive_at(&seen, 79), [0.0; 3]);
    assert_eq!(drive_at(&seen, 80), GO);
    assert_eq!(drive_at(&seen, 104), GO);
    assert_eq!(drive_at(&seen, 105), [0.0; 3]);
    assert_eq!(r.shared.drive_expiries.load(Relaxed), 2);
}

#[test]
fn a_refresh_extends_an_expiring_drive_and_a_plain_drive_request_ends_the_expiry() {
    let (mut r, seen) = drive_rig();
    r.request(1, drive_for(0.1), 0.0); // at 0.020 s: would end at state 60
    for seq in 11..=40 {
        r.send(seq).unwrap();
    }
    // a refresh after state 40 (0.080 s), valid 0.1 s: the drive now ends at state 90
    r.request(2, drive_for(0.1), 0.0);
    for seq in 41..=100 {
        r.send(seq).unwrap();
    }
    assert_eq!(drive_at(&seen, 60), GO, "the first validity was extended");
    assert_eq!(drive_at(&seen, 89), GO);
    assert_eq!(drive_at(&seen, 90), [0.0; 3]);
    assert_eq!(
        r.shared.drive_expiries.load(Relaxed),
        1,
        "one expiry, not two"
    );

    // refreshes due at the very state the drive expires at win (applied before the expiry)
    r.request(3, drive_for(0.02), 0.0); // after state 100 (0.200 s): ends at state 110
    r.request(4, drive_for(0.02), 0.220); // due at state 110 itself: now ends at state 120
    for seq in 101..=125 {
        r.send(seq).unwrap();
    }
    assert_eq!(drive_at(&seen, 110), GO);
    assert_eq!(drive_at(&seen, 119), GO);
    assert_eq!(drive_at(&seen, 120), [0.0; 3]);
    assert_eq!(r.shared.drive_expiries.load(Relaxed), 2);

    // a plain drive request replaces the expiring one: it never expires
    r.request(5, drive_for(0.02), 0.0);
    r.request(
        6,
        RtCommand::Plugin(crate::plugin::PluginRequest::SetDrive {
            values: [0.1, 0.0, 0.0],
        }),
        0.0,
    );
    for seq in 126..=300 {
        r.send(seq).unwrap();
    }
    assert_eq!(drive_at(&seen, 300), [0.1, 0.0, 0.0]);
    assert_eq!(r.shared.drive_expiries.load(Relaxed), 2);
    assert!(r.acks().iter().all(|a| a.result.is_ok()));
}

#[test]
fn a_zero_negative_non_finite_or_too_long_validity_is_refused_with_its_reason() {
    let (mut r, seen) = drive_rig();
    let bad = [
        0.0,
        -0.0,
        -0.5,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        chiron_ipc_types::control::MAX_DRIVE_VALIDITY_S * 1.0001,
    ];
    for (id, &v) in bad.iter().enumerate() {
        r.request(id as u64, drive_for(v), 0.0);
    }
    for seq in 11..=20 {
        r.send(seq).unwrap();
    }
    let a = r.acks();
    assert_eq!(a.len(), bad.len());
    let reason = format!(
        "drive validity must be a duration in (0, {}] s of HAL time",
        chiron_ipc_types::control::MAX_DRIVE_VALIDITY_S
    );
    for (ack, v) in a.iter().zip(bad) {
        assert_eq!(ack.result, Err(reason.as_str()), "validity {v}");
        assert_eq!(ack.applied_at_s, 0.0);
    }
    assert_eq!(drive_at(&seen, 20), [0.0; 3], "nothing reached the plugin");
    assert_eq!(r.rt.drive_expires_at_s, None);
}

#[test]
fn a_new_hal_epoch_ends_an_expiring_drive_at_once() {
    let (mut r, seen) = drive_rig();
    r.request(1, drive_for(5.0), 0.0);
    r.send(11).unwrap();
    assert_eq!(drive_at(&seen, 11), GO);
    // a new HAL restarts its clock (sequence and HAL time from 1): the old clock's expiry
    // means nothing there
    r.epoch = 8;
    r.publish_list(8, None);
    r.send(1).unwrap();
    assert_eq!(drive_at(&seen, 1), [0.0; 3]);
    assert_eq!(r.rt.drive_expires_at_s, None);
}
