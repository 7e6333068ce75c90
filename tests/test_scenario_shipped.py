"""The scenario files we ship: valid against the schema now; the circuit scenarios differ in the
one line that names the circuit FMU (plus their name)."""

import difflib
import tomllib

import pytest

from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.scenario import Scenario
from hamr_cosim.scenario.loader import ENDPOINT

SHIPPED = sorted(SCENARIO_DIR.glob("*.toml"))
# the open-loop baselines; the paper's gaits and the jump extend the baseline with a plan (below)
OPEN_LOOP = [p for p in SHIPPED if "extends" not in tomllib.loads(p.read_text())]
# the paper's "manually tuned" comparison: the heuristic trot at each gait's frequency and surface
HEURISTIC = [p for p in SHIPPED if p.stem.startswith("heuristic-")]
PLANNED = [p for p in SHIPPED if p not in OPEN_LOOP and p not in HEURISTIC]
SURFACES = {"teflon": 0.29, "cardstock": 0.51, "sandpaper": 1.02}


def test_the_baseline_and_one_scenario_per_circuit_model_ship():
    names = {p.stem for p in SHIPPED}
    assert {"trot_10hz_cardstock_heuristic", "circuit_piezo_lumped", "circuit_piezo_ideal", "circuit_piezo_nonlinear"} <= names


@pytest.mark.parametrize("path", OPEN_LOOP, ids=[p.stem for p in OPEN_LOOP])
def test_shipped_scenarios_pass_the_schema_and_name_declared_roles(path):
    spec = Scenario.model_validate(tomllib.loads(path.read_text()))
    assert spec.name == path.stem
    roles = set(spec.fmus)
    assert roles == {"controller", "piezo_drive", "mechanics", "mocap", "encoder"}
    for c in spec.connections:
        for end in [c.source, *c.targets]:
            assert ENDPOINT.match(end).group(1) in roles
    assert spec.fmus["mocap"].step == pytest.approx(0.002) and spec.master.step == pytest.approx(0.0004)
    assert spec.gains.Kp_swing == spec.gains.Kd_lift == 0.0  # open loop
    assert spec.surface.mu == pytest.approx(0.51)


def test_swapping_the_circuit_model_is_one_line():
    a = (SCENARIO_DIR / "circuit_piezo_lumped.toml").read_text().splitlines()
    for other in ("circuit_piezo_ideal.toml", "circuit_piezo_nonlinear.toml"):
        b = (SCENARIO_DIR / other).read_text().splitlines()
        changed = [ln for ln in difflib.unified_diff(a, b, lineterm="", n=0) if ln[:1] in "+-" and ln[:3] not in ("+++", "---")]
        body = [ln for ln in changed if not ln[1:].startswith(("name =", "description ="))]
        assert len(body) == 2 and all("fmu = \"fmus/build/" in ln for ln in body), changed


@pytest.mark.parametrize("path", HEURISTIC, ids=[p.stem for p in HEURISTIC])
def test_each_paper_gait_has_its_heuristic_baseline(path):
    from hamr_cosim.scenario.loader import read_scenario_document

    spec = Scenario.model_validate(read_scenario_document(path))
    _, frequency, surface = path.stem.split("-")
    assert spec.name == path.stem and (SCENARIO_DIR / f"gait-{frequency}-{surface}.toml").is_file()
    assert spec.plan.source == "heuristic" and spec.plan.frequency_hz == float(frequency.removesuffix("hz"))
    assert spec.surface.mu == pytest.approx(SURFACES[surface])
    assert spec.gains.Kp_swing == spec.gains.Kp_lift == spec.gains.Kd_swing == spec.gains.Kd_lift == 0.0
    assert spec.duration_cycles == 15
    # the ramp's two cycles are left out, as in the gait it is compared with
    assert spec.gains.ramp_time * spec.plan.frequency_hz == pytest.approx(2.0) and spec.metrics.skip_cycles == 2


@pytest.mark.parametrize("path", PLANNED, ids=[p.stem for p in PLANNED])
def test_paper_gaits_extend_the_baseline_with_their_plan_surface_and_gains(path):
    from hamr_cosim.scenario.loader import read_scenario_document

    spec = Scenario.model_validate(read_scenario_document(path))
    assert spec.name == path.stem
    assert set(spec.fmus) == {"controller", "piezo_drive", "mechanics", "mocap", "encoder"}
    assert spec.plan.source == "planned"
    assert spec.gains.Kp_swing > 0 and spec.gains.Kd_lift > 0  # closed loop (eq. 22)
    surface = SURFACES[path.stem.split("-")[-1]]
    assert spec.surface.mu == pytest.approx(surface)
    if spec.plan.behaviour == "gait":
        assert spec.plan.frequency_hz == float(path.stem.split("-")[1].removesuffix("hz"))
        assert spec.duration_cycles == 15


GAITS = [p for p in PLANNED if p.stem.startswith("gait-")]


def test_the_paper_gaits_plan_the_papers_advance_and_leave_the_ramp_out():
    gains = {}
    for path in GAITS:
        from hamr_cosim.scenario.loader import read_scenario_document

        spec = Scenario.model_validate(read_scenario_document(path))
        assert spec.plan.goal_mm == 12.0  # "slightly less than twice the maximum swing displacement"
        assert spec.metrics.skip_cycles == 2 and spec.gains.ramp_time * spec.plan.frequency_hz == pytest.approx(2.0)
        key = spec.plan.frequency_hz
        values = spec.gains.as_parameters()
        values.pop("ramp_time")
        gains.setdefault(key, values)
        assert values == gains[key], path.name  # one design per frequency, whatever the surface
    assert gains[2.0] == gains[10.0] and gains[30.0] != gains[10.0]


@pytest.mark.slow
def test_the_shipped_gains_are_the_design_for_each_frequency(model):
    from hamr_cosim.scenario.loader import read_scenario_document
    from hamr_cosim.tuning import design_gains

    for frequency in (2, 10, 30):
        spec = Scenario.model_validate(read_scenario_document(SCENARIO_DIR / f"gait-{frequency}hz-cardstock.toml"))
        designs = design_gains(model, float(frequency), spec.surface.mu)
        for dof, d in designs.items():
            assert getattr(spec.gains, f"Kp_{dof}") == pytest.approx(d.kp, rel=1e-3)
            assert getattr(spec.gains, f"Kd_{dof}") == pytest.approx(d.kd, rel=1e-3)
