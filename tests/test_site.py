"""The site's gravity: declared once (``params.site`` in pipeline.yaml) and handed to every stage
that calibrates against gravity."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

import strapcal.api as api
from strapcal.calibration.site import Site
from strapcal.errors import ConfigError
from strapcal.fit.gravity import local_gravity

ROOT = Path(__file__).resolve().parents[1]


def _project(tmp_path: Path, site: str | None) -> Path:
    shutil.copy(ROOT / "pipeline.yaml", tmp_path / "pipeline.yaml")
    text = (tmp_path / "pipeline.yaml").read_text()
    if site is not None:
        text = text.replace("params:\n", f"params:\n  site: {site}\n", 1)
    (tmp_path / "pipeline.yaml").write_text(text)
    return tmp_path


def test_site_gravity_reaches_every_stage_that_fits_against_gravity(tmp_path: Path) -> None:
    pipe = api.load_project(project=_project(tmp_path, "{latitude_deg: 52.0, height_m: 100}"))
    g = local_gravity(latitude_deg=52.0, height_m=100.0)
    got = {
        name: decl.params.g_local
        for name, decl in pipe.stages.items()
        if hasattr(decl.params, "g_local")
    }
    assert set(got) >= {"axis", "acc_triad", "acc_convex", "truth"}
    assert all(v == pytest.approx(g, abs=1e-12) for v in got.values()), got
    assert pipe.stages["acc_triad"].params.site().gravity == pytest.approx(g, abs=1e-12)


def test_a_stage_that_declares_its_own_gravity_keeps_it(tmp_path: Path) -> None:
    root = _project(tmp_path, "{gravity: 9.80}")
    text = (root / "pipeline.yaml").read_text()
    text = text.replace(
        "  axis:\n    uses: fit.axis\n",
        "  axis:\n    uses: fit.axis\n    params: {g_local: 9.79}\n",
    )
    (root / "pipeline.yaml").write_text(text)
    pipe = api.load_project(project=root)
    assert pipe.stages["axis"].params.g_local == 9.79
    assert pipe.stages["acc_triad"].params.g_local == 9.80


def test_a_changed_site_makes_the_fits_stale(tmp_path: Path) -> None:
    root = _project(tmp_path, "{gravity: 9.80665}")
    api.run(project=root, executor="inline", quiet=True, targets=("acc_triad",))
    assert all(s.state == "up to date" for s in api.status(project=root, targets=("acc_triad",)))
    text = (root / "pipeline.yaml").read_text().replace("gravity: 9.80665", "gravity: 9.81")
    (root / "pipeline.yaml").write_text(text)
    state = {s.instance: s for s in api.status(project=root, targets=("acc_triad",))}
    assert state["acc_triad@sim-0001"].state == "stale"
    assert state["axis@sim-0001"].state == "stale"
    assert state["simulate@sim-0001"].state == "up to date"  # the simulation has no site
    assert any("g_local" in r for r in state["acc_triad@sim-0001"].reasons)


@pytest.mark.parametrize(
    ("site", "message"),
    [
        ("{gravity: 1.0}", "not an Earth gravity"),
        ("{gravity: 9.8, latitude_deg: 45}", "not both"),
        ("{latitude: 45}", "unknown key 'latitude'"),
        ("{latitude_deg: 95}", "latitude_deg"),
        ("9.81", "must be a mapping"),
    ],
)
def test_bad_sites_are_located_one_line_errors(tmp_path: Path, site: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        api.load_project(project=_project(tmp_path, site))
    text = str(err.value)
    assert re.match(r"pipeline\.yaml:\d+:\d+: params\.site", text), text
    assert message in text and "\n" not in text


def test_site_from_latitude_is_wgs84_normal_gravity() -> None:
    assert Site.declared(latitude_deg=45.0).gravity == pytest.approx(9.80620, abs=1e-5)
    assert Site().gravity == 9.80665
    with pytest.raises(ConfigError, match="height_m needs latitude_deg"):
        Site.declared(height_m=10.0)
