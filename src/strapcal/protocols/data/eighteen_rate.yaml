# Eighteen rate-table directions for the gyro triad fit (Eq. 15, Table 4): the unit is mounted so
# that each axis in turn, both ways, and the 12 halfway directions are vertical and spun about it.
name: eighteen_rate
version: 1
description: >-
  Eighteen rate-table plateaus for the gyro triad fit (Eq. 15): the spin axis (vertical, pointing
  up, so gravity lies along it) is each platform axis both ways and the 12 halfway directions
  between two axes, at 100 deg/s.
sensor: gyr
options:
  rate_dps: 100
steps:
  - {kind: rate, duration_s: 2, rate_axis: '+x', rate_dps: 100, gravity: '+x', label: '+x +100 deg/s', prompt: 'Mount the unit with +X up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-x', rate_dps: 100, gravity: '-x', label: '-x +100 deg/s', prompt: 'Mount the unit with -X up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+y', rate_dps: 100, gravity: '+y', label: '+y +100 deg/s', prompt: 'Mount the unit with +Y up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-y', rate_dps: 100, gravity: '-y', label: '-y +100 deg/s', prompt: 'Mount the unit with -Y up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+z', rate_dps: 100, gravity: '+z', label: '+z +100 deg/s', prompt: 'Mount the unit with +Z up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-z', rate_dps: 100, gravity: '-z', label: '-z +100 deg/s', prompt: 'Mount the unit with -Z up on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+x+y', rate_dps: 100, gravity: '+x+y', label: '+x+y +100 deg/s', prompt: 'Mount the unit with +X and +Y both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+x-y', rate_dps: 100, gravity: '+x-y', label: '+x-y +100 deg/s', prompt: 'Mount the unit with +X and -Y both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-x+y', rate_dps: 100, gravity: '-x+y', label: '-x+y +100 deg/s', prompt: 'Mount the unit with -X and +Y both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-x-y', rate_dps: 100, gravity: '-x-y', label: '-x-y +100 deg/s', prompt: 'Mount the unit with -X and -Y both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+x+z', rate_dps: 100, gravity: '+x+z', label: '+x+z +100 deg/s', prompt: 'Mount the unit with +X and +Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+x-z', rate_dps: 100, gravity: '+x-z', label: '+x-z +100 deg/s', prompt: 'Mount the unit with +X and -Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-x+z', rate_dps: 100, gravity: '-x+z', label: '-x+z +100 deg/s', prompt: 'Mount the unit with -X and +Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-x-z', rate_dps: 100, gravity: '-x-z', label: '-x-z +100 deg/s', prompt: 'Mount the unit with -X and -Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+y+z', rate_dps: 100, gravity: '+y+z', label: '+y+z +100 deg/s', prompt: 'Mount the unit with +Y and +Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '+y-z', rate_dps: 100, gravity: '+y-z', label: '+y-z +100 deg/s', prompt: 'Mount the unit with +Y and -Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-y+z', rate_dps: 100, gravity: '-y+z', label: '-y+z +100 deg/s', prompt: 'Mount the unit with -Y and +Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
  - {kind: rate, duration_s: 2, rate_axis: '-y-z', rate_dps: 100, gravity: '-y-z', label: '-y-z +100 deg/s', prompt: 'Mount the unit with -Y and -Z both 45 deg from vertical on the rate table and spin at +100 deg/s'}
