# strapcal pipeline (schema 1). Stages run per unit (foreach: units) or over the fleet (collect: units);
# outputs are cached under stages/ by content and recorded in pipeline.lock (commit that file).
schema: 1
project: my-imus

# Every folder under datasets/ is a unit (datasets/<unit>/<session>/samples.parquet + session.yaml).
units: {glob: "*"}

# Shared values, referenced from stage params as ${params.name}.
params: {}

# Python files (relative to this folder) that register extra stages with @strapcal.pipeline.stage.
plugins: []

stages:
  ingest:
    uses: ingest.datasets
    foreach: units
