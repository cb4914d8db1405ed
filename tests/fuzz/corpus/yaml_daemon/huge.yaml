threads:
  rt_main: {period: 1e308, prio: 99999999999}
