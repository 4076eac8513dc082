# Temperature calibration on chamber plateaus: a six-position schedule repeated at each set-point
# after a soak, so biases and scales can be fitted as polynomials in (T - T_ref).
name: thermal_plateaus
version: 1
description: >-
  Six static poses (each axis up and down) repeated at chamber set-points -10, 5, 25, 45 and 60 C,
  each after a 600 s soak with the unit still, for bias and scale temperature polynomials.
sensor: both
options:
  t_ref_c: 25
  soak_s: 600
steps:
  - repeat:
      temperatures_c: [-10, 5, 25, 45, 60]
      soak_s: 600
      steps:
        - {kind: static, duration_s: 5, gravity: +x, label: '+x up @ {t} C', prompt: Place the unit with +X up and keep it still}
        - {kind: static, duration_s: 5, gravity: -x, label: '-x up @ {t} C', prompt: Place the unit with -X up and keep it still}
        - {kind: static, duration_s: 5, gravity: +y, label: '+y up @ {t} C', prompt: Place the unit with +Y up and keep it still}
        - {kind: static, duration_s: 5, gravity: -y, label: '-y up @ {t} C', prompt: Place the unit with -Y up and keep it still}
        - {kind: static, duration_s: 5, gravity: +z, label: '+z up @ {t} C', prompt: Place the unit with +Z up and keep it still}
        - {kind: static, duration_s: 5, gravity: -z, label: '-z up @ {t} C', prompt: Place the unit with -Z up and keep it still}
