# strapcal pipeline (schema 1): the default project.
#
# One simulated unit of the reference paper's design (ADXL202 duty-cycle accelerometers, ADXRS150
# rate gyros) recorded through the paper's procedure: a tilt sweep (Table 1), a rate sweep
# (Table 3), the 18-position schedule (Table 2) and an 18-direction rate table (Table 4).
# `strapcal run` writes reports/sim-0001.html and reports/fleet.html.
schema: 1
project: strapcal-demo

units: [sim-0001]

params:
  preset: paper
  seed: 7

stages:
  simulate:
    uses: sim.simulate
    foreach: units
    params:
      preset: ${params.preset}
      seed: ${params.seed}

  segment:
    uses: segment.detect
    foreach: units
    deps: {samples: simulate.samples, sessions: simulate.sessions}

  axis:
    uses: fit.axis
    foreach: units
    deps: {segments: segment.segments, sessions: simulate.sessions}

  acc_triad:
    uses: fit.acc_triad
    foreach: units
    deps: {segments: segment.segments, sessions: simulate.sessions, axis: axis.coefficients}

  gyr_triad:
    uses: fit.gyr_triad
    foreach: units
    deps:
      segments: segment.segments
      sessions: simulate.sessions
      axis: axis.coefficients
      acc_triad: acc_triad.coefficients
      acc_covariance: acc_triad.covariance

  acc_convex:
    uses: fit.acc_convex
    foreach: units
    deps: {segments: segment.segments, sessions: simulate.sessions, axis: axis.coefficients}

  truth:
    uses: sim.truth_for_fit
    foreach: units
    deps:
      truth: simulate.truth
      truth_segments: simulate.truth_segments
      sessions: simulate.sessions
      segments: segment.segments
      axis: axis.coefficients
      axis_points: axis.points
      acc_triad: acc_triad.coefficients
      gyr_triad: gyr_triad.coefficients

  thermal:
    uses: thermal.fit
    foreach: units
    deps:
      sessions: simulate.sessions
      segments: segment.segments
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients

  report:
    uses: report.unit
    foreach: units
    deps:
      sessions: simulate.sessions
      segments: segment.segments
      samples: simulate.samples
      truth: truth.truth
      axis_coefficients: axis.coefficients
      axis_points: axis.points
      acc_coefficients: acc_triad.coefficients
      acc_residuals: acc_triad.residuals
      gyr_coefficients: gyr_triad.coefficients
      gyr_residuals: gyr_triad.residuals
      convex_coefficients: acc_convex.coefficients
      thermal: thermal.thermal
      thermal_status: thermal.status
    outs:
      html: reports/{unit}.html

  # The unit's calibration file of the certified method (give it the report's params.method):
  # what `strapcal apply`, `strapcal export UNIT` and `strapcal export FILE` read.
  calibration:
    uses: calibration.file
    foreach: units
    deps:
      sessions: simulate.sessions
      axis_coefficients: axis.coefficients
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients
      acc_conversions: acc_triad.conversions
      gyr_conversions: gyr_triad.conversions
      thermal: thermal.thermal
    outs:
      calibration: reports/{unit}.cal.json

  registry:
    uses: fleet.registry
    collect: units
    deps:
      sessions: simulate.sessions
      axis_coefficients: axis.coefficients
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients

  audit:
    uses: fleet.audit
    collect: units
    deps: {registry: registry.registry, thermal: thermal.thermal}

  fleet_report:
    uses: report.fleet
    collect: units
    deps:
      sessions: simulate.sessions
      axis_coefficients: axis.coefficients
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients
      audit: audit.audit
    outs:
      html: reports/fleet.html
