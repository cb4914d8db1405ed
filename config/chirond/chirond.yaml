# chirond's top-level configuration, shaped like the XBot2 file of the thesis (appendix A.3).
# Every field is optional: omitted fields take these built-in defaults.

robot:
  # urdf_path: /etc/chiron/robots/centauro/centauro.urdf        # default: built-in robot
  # robot_config_path: /etc/chiron/robots/centauro/centauro.yaml  # motor_pd gains, q_init homing

threads:
  rt_main:  {sched: fifo,  prio: 60, period: 0.002, core_id: 1}
  nrt_main: {sched: other, prio: 0,  period: 0.005}

plugins:
  homing:
    type: homing
    thread: rt_main
    autostart: true
    params:
      duration: 0          # s; 0 = chosen from max_velocity
      max_velocity: 0.5    # rad/s peak joint speed
      min_duration: 1.0    # s

watchdog:
  hal_lost_periods: 10     # HAL silent this many periods -> "HAL lost", plugins stopped
  lockstep_hal_lost_s: 0.5 # a lockstep (simulated) HAL counts as lost after this silence
  overrun_limit: 0         # misses per window that stop the plugins (0 = count only)
  overrun_window: 500      # cycles
  wait: sleep_then_spin    # sleep_then_spin | event | spin_then_wait (scripts/bench-wake)
  spin_margin_us: 100      # start polling this long before the state is due
  cpu_dma_latency_us: null # µs asked of every CPU's wake-up (0: idle cores poll; dedicated computers only, README)
  safe_damping: 20.0       # N·m·s/rad, damping of the daemon's safe commands

safety:
  torque_rate: 5000.0      # N·m/s: largest change of any joint's applied torque (final command)
  torque_rate_joints: {}   # joint name -> N·m/s, overrides
  hold_ramp_s: 0.3         # daemon hold: blend from the applied torque, s
  wheel_deceleration: 4.0  # daemon hold: wheels come to rest at this rate, rad/s²
  weight_support: true     # daemon hold: gravity + contact-force feed-forward (false: gravity only)
  stall_cycles: 8          # states missed in a row: the daemon stalled, the HAL held -> daemon hold
  rt_stall_s: 1.0          # RT thread silent this long -> fault, no WATCHDOG=1, exit code 2
