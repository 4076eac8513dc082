"""Plugins are project files only; ingest refuses channels that are not numbers.

Both through the real CLI, as a user meets them: a pipeline.yaml naming a plugin outside the
project (even the read-only ``status`` used to execute it), and a recording whose gyro column is
Boolean (it used to pass ingest and fail much later as "no accepted static segment").
"""

from __future__ import annotations

import datetime
import io
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from engine_plugins.projects import cli, make_project
from strapcal.cli import app
from strapcal.errors import InputError
from strapcal.ingest.readers import finish_samples, read_csv, read_parquet
from test_ingest_readers import known_frame

#: A plugin that leaves a marker file beside itself when it is executed.
MARKER_PLUGIN = (
    "from pathlib import Path\nPath(__file__).with_suffix('.ran').write_text('executed')\n"
)


def _pipeline_with_plugin(root: Path, plugin: str) -> None:
    text = (root / "pipeline.yaml").read_text()
    old = "plugins: [toy_source.py, toy.py]"
    assert old in text
    (root / "pipeline.yaml").write_text(
        text.replace(old, f"plugins: [toy_source.py, toy.py, {plugin!r}]")
    )


def _one_line_error(res: object) -> str:
    assert res.returncode != 0, res.stdout  # type: ignore[attr-defined]
    lines = res.stderr.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1, res.stderr  # type: ignore[attr-defined]
    assert "Traceback" not in lines[0]
    return lines[0]


# ------------------------------------------------------------------------------------- plugins
@pytest.mark.parametrize("form", ["absolute", "dotdot", "symlink"])
def test_plugin_outside_the_project_is_refused_and_not_executed_by_status(
    tmp_path: Path, form: str
) -> None:
    root = make_project(tmp_path)
    outside = tmp_path / "evil.py"
    outside.write_text(MARKER_PLUGIN)
    if form == "absolute":
        given = str(outside)
    elif form == "dotdot":
        given = "../evil.py"
    else:
        (root / "extra.py").symlink_to(outside)
        given = "extra.py"
    _pipeline_with_plugin(root, given)
    line = _one_line_error(cli(root, "status"))
    assert "pipeline.yaml:" in line and "plugins[2]" in line and repr(given) in line
    assert "outside the project" in line or "absolute" in line or "'..'" in line
    assert not outside.with_suffix(".ran").exists(), "the outside plugin was executed"


def test_plugin_outside_the_project_is_refused_by_run_dag_and_show(tmp_path: Path) -> None:
    root = make_project(tmp_path)
    outside = tmp_path / "evil.py"
    outside.write_text(MARKER_PLUGIN)
    _pipeline_with_plugin(root, "sub/../../evil.py")
    for args in (("run",), ("dag",), ("show", "src@u1")):
        line = _one_line_error(cli(root, *args))
        assert "plugins[2]" in line, (args, line)
    assert not outside.with_suffix(".ran").exists()
    assert not (root / "pipeline.lock").exists()


def test_project_plugin_in_a_subfolder_loads_and_status_executes_it(tmp_path: Path) -> None:
    """The documented choice: status (like run) imports the project's own plugins."""
    root = make_project(tmp_path)
    (root / "plugins").mkdir()
    (root / "plugins" / "mark.py").write_text(MARKER_PLUGIN)
    _pipeline_with_plugin(root, "plugins/mark.py")
    res = cli(root, "status")
    assert res.returncode == 0, res.stderr
    assert (root / "plugins" / "mark.ran").read_text() == "executed"


# ------------------------------------------------------------------------------------ channels
def _import(src: Path, project: Path, *extra: str) -> tuple[int, str]:
    res = CliRunner().invoke(
        app,
        ["import", str(src), "--unit", "u1", "--session", "s1", "--project", str(project), *extra],
    )
    return res.exit_code, res.stderr


def test_import_refuses_a_boolean_gyro_channel(tmp_path: Path) -> None:
    frame = known_frame().with_columns(pl.col("gyr_x") > 0.0)
    src = tmp_path / "rec.csv"
    frame.write_csv(src)  # written as true/false, which the CSV reader reads back as Boolean
    project = tmp_path / "proj"
    code, err = _import(src, project, "--sample-rate", "100")
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(src) in lines[0] and "'gyr_x'" in lines[0] and "Boolean" in lines[0]
    assert not (project / "datasets" / "u1").exists()
    # The same recording with the channel as numbers imports.
    known_frame().write_csv(src)
    code, err = _import(src, project, "--sample-rate", "100")
    assert code == 0, err


def test_mapped_column_is_named_as_in_the_file(tmp_path: Path) -> None:
    frame = known_frame().rename({"gyr_z": "spin"}).with_columns(pl.col("spin") > 1.0)
    src = tmp_path / "rec.parquet"
    frame.write_parquet(src)
    with pytest.raises(InputError, match=r"rec\.parquet: column 'spin' \(mapped to gyr_z\)"):
        read_parquet(src, mapping={"gyr_z": "spin"}, sample_rate_hz=100.0)


def test_date_time_column_and_date_channel_are_refused(tmp_path: Path) -> None:
    base = known_frame()
    stamps = [
        datetime.datetime(2024, 1, 1) + datetime.timedelta(milliseconds=10 * i)
        for i in range(base.height)
    ]
    src = tmp_path / "dt.parquet"
    base.with_columns(pl.Series("t", stamps)).write_parquet(src)
    with pytest.raises(InputError, match=r"column 't' holds Datetime"):
        read_parquet(src, sample_rate_hz=100.0)
    src = tmp_path / "date.parquet"
    base.with_columns(pl.lit(datetime.date(2024, 1, 1)).alias("acc_y")).write_parquet(src)
    with pytest.raises(InputError, match=r"column 'acc_y' holds Date"):
        read_parquet(src, sample_rate_hz=100.0)


def test_integer_counts_and_numeric_text_are_still_read(tmp_path: Path) -> None:
    """Counts as Int16 and numbers written as text are numbers: they pass the type check."""
    base = known_frame()
    counts = base.with_columns(
        (pl.col(c) * 1000).round().cast(pl.Int16) for c in ("acc_x", "acc_y", "acc_z")
    )
    src = tmp_path / "counts.parquet"
    counts.write_parquet(src)
    res = read_parquet(src, sample_rate_hz=100.0, acc_unit="counts", unit_check=((0, 0, 0), 9807.0))
    np.testing.assert_array_equal(res.samples["acc_z"].to_numpy(), counts["acc_z"].to_numpy())
    text = base.with_columns(pl.col("gyr_y").cast(pl.String))
    src = tmp_path / "text.parquet"
    text.write_parquet(src)
    res = read_parquet(src, sample_rate_hz=100.0)
    np.testing.assert_allclose(res.samples["gyr_y"].to_numpy(), base["gyr_y"].to_numpy())


def test_csv_column_of_words_names_the_column(tmp_path: Path) -> None:
    frame = known_frame().with_columns(pl.lit("still").alias("gyr_y"))
    src = tmp_path / "words.csv"
    frame.write_csv(src)
    with pytest.raises(InputError, match=r"words\.csv: non-numeric values.*'gyr_y'"):
        read_csv(src, sample_rate_hz=100.0)


def test_frames_of_the_log_readers_are_checked_too() -> None:
    """finish_samples (the log readers' common exit) refuses a Boolean channel of its frame."""
    frame = known_frame().with_columns(pl.col("gyr_y") > 0.0)
    with pytest.raises(
        InputError, match=r"log\.ulg \(sensor_combined\): column 'gyr_y' holds Boolean"
    ):
        finish_samples(
            frame,
            source="log.ulg (sensor_combined)",
            sample_rate_hz=100.0,
            raw_units={"acc": "m/s^2", "gyr": "deg/s"},
            time_from_index=False,
        )


def test_run_refuses_a_boolean_channel_in_a_dataset(tmp_path: Path) -> None:
    """A samples.parquet written by hand with a Boolean gyro channel fails the ingest stage with a
    one-line reason naming the file and column, instead of failing later as "no accepted static
    segment"."""
    from strapcal.ingest.session import read_samples_parquet

    frame = pl.DataFrame(
        {
            "t": [0.0, 0.01],
            **{f"acc_{a}": [0.0, 0.0] for a in "xyz"},
            "gyr_x": [True, False],
            "gyr_y": [0.0, 0.0],
            "gyr_z": [0.0, 0.0],
        }
    )
    buf = io.BytesIO()
    frame.write_parquet(buf)
    with pytest.raises(InputError, match=r"^u/s/samples\.parquet: column 'gyr_x' holds Boolean"):
        read_samples_parquet(buf.getvalue(), source="u/s/samples.parquet")
