# strapcal pipeline (schema 1): a simulated fleet, the template of benchmarks/fleet.py and of the
# fleet end-to-end tests (they copy it into a temporary project and replace `units`).
#
# Each unit of the reference paper's design is recorded in the 18-position schedule (Table 2) and
# an 18-direction rate table (Table 4) at three chamber temperatures, at a low sample rate to keep
# a large fleet fast. The triad fits use the nominal per-axis conversion (no tilt sweep), the
# temperature model fits every triad parameter across the three temperatures, and the fleet
# stages stack every calibration into the registry, audit it and report the fleet.
schema: 1
project: strapcal-fleet

units: [fleet-0001, fleet-0002]

params:
  preset: paper
  seed: 11
  sample_rate_hz: 50.0

stages:
  simulate:
    uses: sim.simulate
    foreach: units
    params:
      preset: ${params.preset}
      seed: ${params.seed}
      protocols: [eighteen_position, eighteen_rate]
      sample_rate_hz: ${params.sample_rate_hz}
      temperatures_c: [5.0, 25.0, 45.0]

  segment:
    uses: segment.detect
    foreach: units
    deps: {samples: simulate.samples, sessions: simulate.sessions}

  acc_triad:
    uses: fit.acc_triad
    foreach: units
    deps: {segments: segment.segments, sessions: simulate.sessions}
    params:
      sessions: [eighteen_position]
      methods: [triad_lm]

  # Vector residual: the accelerometer fit nearest in temperature is the gravity reference, so
  # all six gyro angles are resolved at each temperature.
  gyr_triad:
    uses: fit.gyr_triad
    foreach: units
    deps:
      segments: segment.segments
      sessions: simulate.sessions
      acc_triad: acc_triad.coefficients
    params:
      sessions: [eighteen_rate]
      methods: [triad_lm]

  thermal:
    uses: thermal.fit
    foreach: units
    deps:
      sessions: simulate.sessions
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients

  report:
    uses: report.unit
    foreach: units
    # no per-axis stage in this fleet: the certificate needs only the triad fits
    params: {required_inputs: [acc_coefficients, gyr_coefficients]}
    deps:
      sessions: simulate.sessions
      segments: segment.segments
      samples: simulate.samples
      truth: simulate.truth
      acc_coefficients: acc_triad.coefficients
      acc_residuals: acc_triad.residuals
      gyr_coefficients: gyr_triad.coefficients
      gyr_residuals: gyr_triad.residuals
      thermal: thermal.thermal
      thermal_status: thermal.status
    outs:
      html: reports/{unit}.html

  registry:
    uses: fleet.registry
    collect: units
    deps:
      sessions: simulate.sessions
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
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients
      registry: registry.registry
      audit: audit.audit
    outs:
      html: reports/fleet.html
