# One long static recording for the noise model (strapcal noise, the noise.allan stage): the
# overlapping Allan deviation of each axis gives the white noise density N, the bias instability B
# (with its correlation time) and the random walk K. The record must be several times longer than
# the longest averaging time of interest: 2 h resolves B and K of most consumer MEMS units; a few
# minutes give N only. The simulator records this step at its nominal length.
name: allan_static
version: 1
description: >-
  One long static recording (2 h nominal; from minutes for the white noise density to hours for
  bias instability and random walk) with the unit untouched, for the Allan-deviation noise model.
sensor: both
options:
  min_static_s: 60
steps:
  - {kind: static, duration_s: 7200, gravity: +z, label: allan rest, prompt: 'Put the unit +Z up on a rigid, vibration-free surface at constant temperature (no drafts, no sun, powered and warmed up for at least 15 min), start recording and leave it untouched for the whole step; nobody may touch the table or the cable'}
