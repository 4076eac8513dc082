# strapcal pipeline (schema 1). Stages run per unit (foreach: units) or over the fleet
# (collect: units); outputs are cached under stages/ by content and recorded in pipeline.lock
# (commit that file). `strapcal run` writes reports/<unit>.html and reports/fleet.html.
#
# Put recordings in datasets/<unit>/<session>/ (samples.parquet + session.yaml), for example
# with `strapcal import`, `strapcal record` or `strapcal simulate datasets`. Each fit stage picks
# the sessions it uses by session id or protocol name (its `sessions` param).
schema: 1
project: my-imus

# Every folder under datasets/ is a unit.
units: {glob: "*"}

# Shared values, referenced from stage params as ${params.name}. `site` is special: the local
# gravity every fit calibrates against, declared once ({gravity: 9.8123} or
# {latitude_deg: 52.1, height_m: 40}; default standard gravity 9.80665).
params: {}

# Python files (relative to this folder) that register extra stages with @strapcal.pipeline.stage.
plugins: []

stages:
  ingest:
    uses: ingest.datasets
    foreach: units

  segment:
    uses: segment.detect
    foreach: units
    deps: {samples: ingest.samples, sessions: ingest.sessions}

  axis:
    uses: fit.axis
    foreach: units
    deps: {segments: segment.segments, sessions: ingest.sessions}

  acc_triad:
    uses: fit.acc_triad
    foreach: units
    deps: {segments: segment.segments, sessions: ingest.sessions, axis: axis.coefficients}

  gyr_triad:
    uses: fit.gyr_triad
    foreach: units
    deps:
      segments: segment.segments
      sessions: ingest.sessions
      axis: axis.coefficients
      acc_triad: acc_triad.coefficients
      acc_covariance: acc_triad.covariance

  acc_convex:
    uses: fit.acc_convex
    foreach: units
    deps: {segments: segment.segments, sessions: ingest.sessions, axis: axis.coefficients}

  thermal:
    uses: thermal.fit
    foreach: units
    deps:
      sessions: ingest.sessions
      segments: segment.segments
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients

  report:
    uses: report.unit
    foreach: units
    deps:
      sessions: ingest.sessions
      segments: segment.segments
      samples: ingest.samples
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
      sessions: ingest.sessions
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
      sessions: ingest.sessions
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
      sessions: ingest.sessions
      axis_coefficients: axis.coefficients
      acc_coefficients: acc_triad.coefficients
      gyr_coefficients: gyr_triad.coefficients
      audit: audit.audit
    outs:
      html: reports/fleet.html
