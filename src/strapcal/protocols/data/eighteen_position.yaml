# The reference paper's 18-position accelerometer triad schedule (section 3, Eq. 14-17, Table 2):
# each axis up and down plus the 12 halfway 45-degree poses between two axes.
name: eighteen_position
version: 1
description: >-
  Eighteen static poses for the accelerometer triad fit (Eq. 14): each axis up and down and the
  12 halfway poses with two axes at 45 deg from vertical. Orientation need not be precise (the fit
  uses the norm residual |g| - |F^p|), but all 12 triad unknowns are observable.
sensor: acc
options:
  min_static_s: 0.5
steps:
  - {kind: static, duration_s: 1, gravity: '+x', label: '+x up', prompt: 'Place the unit with +X up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-x', label: '-x up', prompt: 'Place the unit with -X up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+y', label: '+y up', prompt: 'Place the unit with +Y up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-y', label: '-y up', prompt: 'Place the unit with -Y up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+z', label: '+z up', prompt: 'Place the unit with +Z up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-z', label: '-z up', prompt: 'Place the unit with -Z up and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+x+y', label: '+x+y up', prompt: 'Place the unit with +X and +Y both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+x-y', label: '+x-y up', prompt: 'Place the unit with +X and -Y both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-x+y', label: '-x+y up', prompt: 'Place the unit with -X and +Y both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-x-y', label: '-x-y up', prompt: 'Place the unit with -X and -Y both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+x+z', label: '+x+z up', prompt: 'Place the unit with +X and +Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+x-z', label: '+x-z up', prompt: 'Place the unit with +X and -Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-x+z', label: '-x+z up', prompt: 'Place the unit with -X and +Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-x-z', label: '-x-z up', prompt: 'Place the unit with -X and -Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+y+z', label: '+y+z up', prompt: 'Place the unit with +Y and +Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '+y-z', label: '+y-z up', prompt: 'Place the unit with +Y and -Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-y+z', label: '-y+z up', prompt: 'Place the unit with -Y and +Z both 45 deg from vertical (pointing up) and keep it still'}
  - {kind: static, duration_s: 1, gravity: '-y-z', label: '-y-z up', prompt: 'Place the unit with -Y and -Z both 45 deg from vertical (pointing up) and keep it still'}
