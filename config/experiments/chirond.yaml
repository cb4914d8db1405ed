# chirond configuration of one experiment run (chiron-experiment fills in {stiffness},
# {attitude}, {contact}, {heading_hold}, {rt_sched} and {rt_prio} per run and writes the result into the run's report folder). Homing starts by
# itself; the runner then stops it and starts `impedance_control` (the thesis's Cartesian
# impedance + contact estimate + attitude) or `omnisteering` (the rigid baseline: legs held by
# joint impedance, wheels and steering driven) through the control service, and sets the
# stiffness of Tables 4.1-4.3 and the attitude gains there too.
# {rt_sched}/{rt_prio}: `other`/0 by default. In lockstep the RT thread is busy for the whole
# run (the simulator answers at once), and a SCHED_FIFO thread busy for seconds hits the
# kernel's RT throttling and stalls every RT process on the machine; lockstep timing does not
# need real-time scheduling. `chiron-experiment --rt-fifo` puts it back to fifo/60 (as deployed).
threads:
  rt_main:  {sched: {rt_sched}, prio: {rt_prio}, period: 0.002}
  nrt_main: {sched: other, prio: 0,  period: 0.005}

plugins:
  homing:
    type: homing
    thread: rt_main
    autostart: true
    params:
      duration: 0
      max_velocity: 0.5
      min_duration: 0.3    # s: the simulated robot spawns in its homing posture
  impedance_control:
    type: impedance_control
    thread: rt_main
    autostart: false
    params:
      stiffness: {stiffness}          # low | medium | high: Tables 4.1-4.3
      stab_control_enable: {attitude} # attitude controller (chapter 5) on at start
      contact_estimate_enable: {contact} # eq. 3.25-3.28/3.21; false for the fixed base (§4.1)
      heading_hold_gain: {heading_hold}  # 1/s; the operator's heading correction on the rough field
  omnisteering:
    type: omnisteering
    thread: rt_main
    autostart: false
    params:
      heading_hold_gain: {heading_hold}  # the same operator for the rigid baseline
