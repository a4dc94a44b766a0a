"""st_opt.testing, the public toolkit for solver-accuracy regression tests: each tool passes on sound
inputs and fails, naming what is wrong, on broken ones.

- assert_kkt: fails on st's approximate answers at exact tolerances (1e-6), passes on ipopt's (its declared
  1e-6; measured <= 2.3e-12).
- assert_agree: ipopt and certified newton agree to 1e-4 mm (measured ~1e-9 mm); st does not (mm).
- check_constraint: passes for every built-in (tests/test_constraints.py) and Expression
  (tests/test_expressions.py); fails here on user subclasses with a hand-written wrong Jacobian, residual,
  Hessian, violation, data baked into the expression, a constant key, per-frame data not subset.
- check_solver: passes for every registered solver (tests/test_solvers_core.py); fails here on solvers that
  mix frames, leave a field empty, claim success on a non-KKT point, and more, naming the clause.
- reference cases: every generated case is reproduced by the solver that produced it within its tolerance
  (the official ones: tests/test_official.py), and confirmed by an independent solver.
- the pytest plugin: registered under pytest11; a user's test file runs with its fixtures.
- st-opt regress: a fresh baseline passes; one that claims more accuracy than is achieved fails with exit 1.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings
from importlib import metadata

import numpy as np
import pytest

import st_opt
from st_opt import Solver, Status
from st_opt.cli import main
from st_opt.constraints import BoneLengths, Constraint, Expression, JointAngle
from st_opt.solvers import get_solver
from st_opt.testing import (FAMILIES, assert_agree, assert_kkt, check_constraint, check_solver, read_official,
                            reference_case, reference_cases)


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=5.0, n_frames=6, seed=1)


# -- assert_kkt ----------------------------------------------------------------------------------

def test_assert_kkt_passes_on_ipopt_and_fails_on_st_at_exact_tolerances(scene):
    problem = scene.problem()
    ipopt = st_opt.solve(problem, "ipopt")
    assert_kkt(ipopt)                                                   # ipopt's declared 1e-6, 1e-6
    # measured: stationarity <= 5e-13; relative feasibility <= 2.3e-12, within IPOPT's constr_viol_tol of
    # tol / 3 = 3.3e-12 on its rows, which are distances in length scales: 1e-11 holds with a margin of 3
    assert_kkt(ipopt, stationarity=1e-11, feasibility=1e-11)
    st = st_opt.solve(problem, "st")
    with pytest.raises(AssertionError) as err:
        assert_kkt(st, stationarity=1e-6, feasibility=1e-6)
    text = str(err.value)
    assert text.startswith("KKT residuals of 'st' beyond tolerance (stationarity 1e-06, relative feasibility 1e-06")
    assert "Frames beyond tolerance: 6 / 6 (100%)" in text
    worst = int(np.argmax(st.kkt.stationarity))
    assert f"Max stationarity: {st.kkt.stationarity[worst]:.3e} (frame {worst})" in text
    assert_kkt(st, stationarity=1.0, feasibility=1.0)                   # st's residuals are ~1e-3: loose passes
    with pytest.raises(st_opt.StOptError, match="declares no kkt_tolerance"):
        assert_kkt(st)


def test_assert_kkt_fails_on_a_frame_that_could_not_be_solved(scene):
    w = np.ones(scene.keypoints.shape[:-1])
    w[2, 1:] = 0.0                                                      # frame 2: one view only
    problem = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w, scene.bone_lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st_opt.solve(problem, "ipopt")
    assert res.status[2] == Status.DEGENERATE
    with pytest.raises(AssertionError, match=r"Frames beyond tolerance: 1 / 6 .*\n.*\n.*\n.*\n\s+2\s+nan"):
        assert_kkt(res)
    assert_kkt(res, frames=np.arange(6) != 2)
    with pytest.raises(st_opt.StOptError, match="frames: expected"):
        assert_kkt(res, frames=[7])


# -- assert_agree --------------------------------------------------------------------------------

def test_assert_agree_exact_solvers_agree_and_st_does_not(scene):
    problem = scene.problem()
    ip, nw, st = (st_opt.solve(problem, m) for m in ("ipopt", "newton", "st"))
    assert nw.certified.all()
    assert_agree(ip, nw, atol=1e-4, objective_rtol=1e-8, problem=problem)
    with pytest.raises(AssertionError) as err:
        assert_agree(st, nw)
    d = np.linalg.norm(st.joints - nw.joints, axis=-1).max(axis=1)
    text = str(err.value)
    assert "Result of 'st' disagrees with 'newton' (atol=0.0001 calibration units, objective_rtol=1e-08)" in text
    assert f"Max joint distance: {d.max():.3e} (frame {int(np.argmax(d))}" in text
    rel = np.abs(st.objective - nw.objective) / np.abs(nw.objective)
    order = [int(line.split()[0]) for line in text.splitlines()[6:-1]]
    assert order == list(np.argsort(-np.maximum(d / 1e-4, rel / 1e-8), kind="stable"))   # the worst first


def test_assert_agree_against_a_reference_case_names_the_joints():
    case = reference_case("certified-round-c4-s2")
    st = st_opt.solve(case.problem, "st")
    with pytest.raises(AssertionError) as err:
        assert_agree(st, case)
    names = case.problem.skeleton.names
    assert any(f"({n})" in str(err.value) or f" {n} " in str(err.value) for n in names)
    assert "'certified-round-c4-s2'" in str(err.value)
    assert_agree(st_opt.solve(case.problem, "ipopt"), case)            # another exact solver: 1e-4 mm


def test_assert_agree_nan_in_both_agrees_in_one_does_not(scene):
    res = st_opt.solve(scene.problem(), "newton")
    other = st_opt.solve(scene.problem(), "newton")
    res.joints[1, 3] = other.joints[1, 3] = np.nan
    res.objective[1] = other.objective[1] = np.nan
    assert_agree(res, other)
    other.joints[1, 3] = 0.0
    with pytest.raises(AssertionError, match="frame 1"):
        assert_agree(res, other)


# -- check_constraint on user subclasses ---------------------------------------------------------

J_ANKLE = 0                                     # h36m: RAnkle


class Height(Constraint):
    """A user's constraint with a hand-written Jacobian: (y_ankle)^2 / 100 = c, say."""

    def __init__(self, factor=2.0):
        self.factor = factor                    # 2: the right derivative; anything else: wrong

    def expression(self, X, p):
        return X[J_ANKLE, 1] ** 2 / 100.0

    def jacobian(self, joints, shared=None):
        out = np.zeros((len(joints), 1) + joints.shape[1:])
        out[:, 0, J_ANKLE, 1] = self.factor * joints[:, J_ANKLE, 1] / 100.0
        return out


class WrongResidual(Height):
    def residual(self, joints, shared=None):
        return super().residual(joints, shared) + 1e-3


class WrongHessian(Height):
    def lagrangian_hessian(self, joints, multipliers, shared=None):
        xx, xs, ss = super().lagrangian_hessian(joints, multipliers, shared)
        return 1.01 * xx, xs, ss


class WrongViolation(Height):
    def bounds(self):
        return np.array([1e9]), np.array([np.inf])

    def violation(self, joints, shared=None):
        return np.zeros(len(joints))            # claims it holds


class Baked(Constraint):
    """Data written into the expression as a constant instead of a parameter."""

    def _declare(self, problem):
        return {"frame_params": {"y": problem.keypoints[:, 0, 0, 1]}}

    def expression(self, X, p):
        return X[0, 1] - float(self._frame_data["y"][0])


class BakedWithStructure(Baked):
    def _structure(self):                       # claims the expression depends on the skeleton only
        return self.skeleton._key()


class ConstantKey(Height):
    def key(self):
        return "height"


class AttributeNotSubset(Constraint):
    """Per-frame data kept in an attribute that a subset of frames does not cut."""

    def _declare(self, problem):
        self.y = np.asarray(problem.keypoints[:, 0, 0, 1])
        return {"frame_params": {"y": self.y}}

    def expression(self, X, p):
        return X[0, 1] - p.y

    def residual(self, joints, shared=None):
        return (joints[:, 0, 1] - self.y)[:, None]


class KneeWithWrongMeasureBounds(JointAngle):
    def measure_bounds(self):
        return np.array([self.max_deg]), np.array([180.0])


def test_check_constraint_passes_a_correct_hand_written_jacobian(scene):
    report = check_constraint(Height(), scene.problem())
    assert report["jacobian"] < 1e-3 and report["residual"] == 0.0


@pytest.mark.parametrize("make, fragment", [
    (lambda: Height(factor=2.02), "the Jacobian disagrees with central differences of the residual"),
    (lambda: WrongResidual(), "the residual differs from CasADi's evaluation of the expression"),
    (lambda: WrongHessian(), "the Lagrangian Hessian disagrees with central differences of the Jacobian"),
    (lambda: WrongViolation(), "violation() differs from the excess of the residual over bounds()"),
    (lambda: Baked(), "the cache key changed when the term was bound to a problem with other data"),
    (lambda: BakedWithStructure(), "the expression built afresh changed"),
    (lambda: ConstantKey(), "key() differs from the key of the expression built afresh"),
    (lambda: AttributeNotSubset(), "evaluating its numeric forms: ValueError"),
    (lambda: KneeWithWrongMeasureBounds("RHip", "RKnee", "RAnkle", 10, 170), "the measure and the residual disagree"),
], ids=["wrong-jacobian", "wrong-residual", "wrong-hessian", "wrong-violation", "baked-data", "baked-structure",
        "constant-key", "not-subset", "measure-bounds"])
def test_check_constraint_fails_on_a_broken_user_subclass(scene, make, fragment):
    with pytest.raises(AssertionError) as err:
        check_constraint(make(), scene.problem())
    assert fragment in str(err.value)
    assert str(err.value).startswith("check_constraint(")


def test_check_constraint_refuses_what_is_not_a_term(scene):
    with pytest.raises(st_opt.StOptError, match="constraint: expected"):
        check_constraint(lambda X: X, scene.problem())
    with pytest.raises(st_opt.StOptError, match="problem: expected"):
        check_constraint(Expression(lambda X: X[0, 0]), scene)


# -- check_solver on broken solvers --------------------------------------------------------------

class Honest(Solver):
    name = "honest_newton"
    supported_constraints = (BoneLengths,)
    requires_bone_lengths = True
    parallel_frames = True
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}

    def run(self, problem):
        return get_solver("newton").run(problem)


class MixesFrames(Honest):
    name = "mixes_frames"

    def run(self, problem):
        out = get_solver("newton").run(problem)
        out.joints = 0.5 * (out.joints + out.joints.mean(axis=0, keepdims=True))   # a frame leaks into the others
        return out


class LeavesAFieldEmpty(Honest):
    name = "leaves_a_field_empty"

    def run(self, problem):
        out = get_solver("newton").run(problem)
        out.lower_bound = np.array([])
        return out


class ClaimsSuccess(Honest):
    """ipopt's answer moved 5 mm (a rigid shift keeps the bones: feasible, not stationary), reported solved."""
    name = "claims_success"
    supported_constraints = (Constraint,)
    requires_bone_lengths = False

    def run(self, problem):
        out = get_solver("ipopt").run(problem)
        out.joints = out.joints + np.array([5.0, 0.0, 0.0])
        out.status = Status.array(Status.SOLVED, problem.n_frames)
        return out


class OwnVocabulary(Honest):
    name = "own_vocabulary"

    def run(self, problem):
        out = get_solver("newton").run(problem)
        out.status = np.array(["converged"] * problem.n_frames, dtype=object)
        return out


class NotDeterministic(Honest):
    name = "not_deterministic"

    def run(self, problem):
        out = get_solver("newton").run(problem)
        out.joints = out.joints + np.random.default_rng().normal(scale=1e-9, size=out.joints.shape)
        return out


class RefusesNothing(Honest):
    name = "refuses_nothing"
    kkt_tolerance = None

    def check(self, problem):
        pass

    def run(self, problem):
        return get_solver("ls").run(problem)


class CertifiesWithoutBound(Honest):
    name = "certifies_without_bound"

    def run(self, problem):
        out = get_solver("newton").run(problem)
        out.lower_bound = None
        return out


class CrashesOnMissingJoints(Honest):
    """Fails the whole batch when a joint is seen by fewer than two views (instead of flagging that frame)."""
    name = "crashes_on_missing_joints"

    def run(self, problem):
        if not (problem.view_counts() >= 2).all():
            raise np.linalg.LinAlgError("Singular matrix")
        return get_solver("newton").run(problem)


@pytest.mark.parametrize("cls, clause, fragment", [
    (MixesFrames, "batched", "frame 0 solved alone differs from the batch's answer"),
    (LeavesAFieldEmpty, "fields", "SolverOutput.lower_bound has shape (0,), expected (3,)"),
    (ClaimsSuccess, "kkt", "demoted to 'inaccurate' by the shared safety net"),
    (OwnVocabulary, "statuses", "'converged', which is not in the shared vocabulary"),
    (NotDeterministic, "deterministic", "different joints"),
    (RefusesNothing, "refuses", "an unsupported constraint (an Expression) was accepted"),
    (CertifiesWithoutBound, "bounds", "certified without a finite lower_bound"),
    (CrashesOnMissingJoints, "independent", "one of garbage, raised LinAlgError: Singular matrix"),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_check_solver_fails_on_a_broken_solver_and_names_the_clause(cls, clause, fragment):
    with pytest.raises(AssertionError) as err:
        check_solver(cls)
    assert f"check_solver({cls.name!r}): clause {clause!r} broken" in str(err.value)
    assert fragment in str(err.value)
    assert cls.name not in st_opt.available_solvers()                   # registered for the check only


def test_check_solver_passes_an_honest_solver_class_and_restores_a_replaced_name():
    report = check_solver(Honest)
    assert set(report.clauses) == {"fields", "statuses", "bounds", "deterministic", "batched", "independent",
                                   "missing", "refuses", "kkt", "usable"}
    assert all(v == "passed" for v in report.clauses.values())
    assert report.result.solver == "honest_newton" and "honest_newton" not in st_opt.available_solvers()

    class Impostor(MixesFrames):
        name = "st"                                                     # a taken name: replaced for the check
    with pytest.raises(AssertionError, match="check_solver\\('st'\\): clause 'batched'"):
        check_solver(Impostor)
    assert type(get_solver("st")).__module__ == "st_opt.solvers.closed_form"


# -- reference cases -----------------------------------------------------------------------------

def test_every_family_is_shipped_with_its_fields():
    cases = reference_cases()
    by_family = {f: [c for c in cases if c.family == f] for f in FAMILIES}
    assert len(by_family["official"]) == 40 and all(by_family.values())
    assert len({c.name for c in cases}) == len(cases)
    for c in cases:
        F = c.n_frames
        assert np.shape(c.joints)[-2:] == (c.problem.n_joints, 3)
        assert c.problem.n_frames == F and np.shape(c.objective) == np.shape(c.certified) == np.shape(c.joints)[:-2]
        assert c.source and c.description and c.atol > 0 and c.objective_rtol > 0
        assert c.tolerance == {"atol": c.atol, "objective_rtol": c.objective_rtol}
        assert c.method in st_opt.available_solvers()
    _, _, raw = read_official()
    assert all(np.array_equal(reference_case(f"official-{r['name']}").joints, r["x_st"]) for r in raw)
    with pytest.raises(st_opt.StOptError, match="unknown family or case"):
        reference_cases("certifed")


@pytest.mark.st_opt_cases("certified", "hard", "constrained")
def test_every_generated_case_is_reproduced_by_the_solver_that_produced_it(reference_case):
    """(The plugin's fixture, with its marker; the official cases: tests/test_official.py.)"""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                                 # the hard frames warn by design
        reference_case.check()


def test_the_generated_answers_are_confirmed_by_independent_solvers():
    """Certified: ipopt reaches them (1e-4 mm, 1e-8), every frame certified, the SDP bound below and within 1e-6.
    Hard: certified by the completion, or not tight and a real gap. Constrained: sqp reaches ipopt's optima."""
    for case in reference_cases("certified"):
        assert np.all(case.certified)
        gap = (case.objective - case.lower_bound) / np.abs(case.objective)
        assert np.all(gap >= -1e-12) and np.all(gap <= 1e-6), case.name
        assert_agree(case.solve("ipopt"), case, atol=1e-4, objective_rtol=1e-8)
    for case in reference_cases("hard"):
        cert, tight = np.asarray(case.certified), np.asarray(case.extras["relaxation_tight"])
        gap = (case.objective - case.lower_bound) / np.abs(case.objective)
        # certified (by newton's hard-case completion): the bound meets the objective within newton's gap_tol;
        # the others are genuinely not tight (sdp agrees) and keep a real gap
        assert np.all(np.asarray(case.extras["hard_case_resolved"])[cert]) and np.all(np.abs(gap[cert]) <= 1e-9)
        assert not np.any(tight[~cert]) and np.all(gap[~cert] > 1e-6), case.name
    assert sum(int(np.sum(~np.asarray(c.certified))) for c in reference_cases("hard")) >= 2
    for case in reference_cases("constrained"):
        assert case.method == "ipopt"
        assert_agree(case.solve("sqp"), case, atol=1e-4, objective_rtol=1e-8)


# -- the pytest plugin ---------------------------------------------------------------------------

def test_the_plugin_is_registered_under_pytest11():
    points = [e for e in metadata.entry_points(group="pytest11") if e.name == "st_opt"]
    assert [e.value for e in points] == ["st_opt.testing.plugin"]


def test_a_users_test_file_gets_the_fixtures(tmp_path):
    (tmp_path / "test_user.py").write_text(textwrap.dedent('''
        import numpy as np
        import pytest
        import st_opt
        from st_opt.testing import assert_agree

        def test_scene_factory_is_seeded(virtual_scene):
            a, b = virtual_scene(n_cameras=3, n_frames=4, seed=7), virtual_scene(n_cameras=3, n_frames=4, seed=7)
            assert np.array_equal(a.keypoints, b.keypoints) and a.keypoints.shape == (4, 3, 17, 2)

        @pytest.mark.st_opt_cases("certified-half-c2-s4", "constrained-symmetry")
        def test_cases(reference_case):
            assert_agree(st_opt.solve(reference_case.problem, "ipopt"), reference_case)

        def test_kkt_solve_passes_ipopt(virtual_scene, kkt_solve):
            assert kkt_solve(virtual_scene(n_frames=3).problem(), "ipopt").success

        def test_kkt_solve_fails_st_at_exact_tolerances(virtual_scene, kkt_solve):
            kkt_solve(virtual_scene(n_frames=3).problem(), "st", stationarity=1e-6, feasibility=1e-6)
    '''))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA", "test_user.py"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    out = proc.stdout
    assert proc.returncode == 1, out + proc.stderr
    assert "test_cases[certified-half-c2-s4]" in out and "test_cases[constrained-symmetry]" in out
    assert "4 passed" in out and "1 failed" in out
    assert "FAILED test_user.py::test_kkt_solve_fails_st_at_exact_tolerances" in out
    assert "KKT residuals of 'st' beyond tolerance" in out


# -- st-opt regress ------------------------------------------------------------------------------

CASES = "certified-round-c4-s2,hard-half-c3-s20,constrained-symmetry"


def test_regress_passes_against_a_fresh_baseline_and_fails_against_a_claim(tmp_path, capsys):
    path = tmp_path / "baseline.json"
    assert main(["regress", "--record", str(path), "--methods", "st,newton,ipopt", "--cases", CASES]) == 0
    assert "baseline written" in capsys.readouterr().out
    data = json.loads(path.read_text())
    runs = {(r["method"], r["case"]): r for r in data["runs"]}
    assert set(runs) == {(m, c) for m in ("st", "newton", "ipopt") for c in CASES.split(",")} - \
        {("st", "constrained-symmetry"), ("newton", "constrained-symmetry")}
    assert {(u["method"], u["case"]) for u in data["unsupported"]} == {("st", "constrained-symmetry"),
                                                                        ("newton", "constrained-symmetry")}
    for key in ("distance_mm", "objective_gap", "stationarity", "feasibility", "certified_share", "time_s"):
        assert all(key in r for r in data["runs"])
    assert runs[("newton", "certified-round-c4-s2")]["certified_share"] == 1.0
    assert runs[("st", "certified-round-c4-s2")]["distance_mm"] > 1e-3            # st is not the optimum
    assert data["versions"]["casadi"] == metadata.version("casadi")

    assert main(["regress", "--baseline", str(path)]) == 0
    assert "no regression beyond the stated tolerances: 7 runs compared" in capsys.readouterr().out

    # a claim within the stated tolerance (ipopt's stationarity 0 instead of ~1e-15; atol 1e-9) still passes
    for r in data["runs"]:
        if r["method"] == "ipopt":
            r["stationarity"] = 0.0
    path.write_text(json.dumps(data))
    assert main(["regress", "--baseline", str(path)]) == 0
    capsys.readouterr()

    # claim more accuracy than st achieves: its distance to the certified optimum 0 mm
    runs = {(r["method"], r["case"]): r for r in data["runs"]}
    runs[("st", "certified-round-c4-s2")]["distance_mm"] = 0.0
    runs[("ipopt", "hard-half-c3-s20")]["certified_share"] = 1.0     # ipopt certifies nothing (newton now does)
    path.write_text(json.dumps(data))
    assert main(["regress", "--baseline", str(path)]) == 1
    out = capsys.readouterr().out
    assert "2 measure(s) regressed beyond the stated tolerances in 2 of 7 runs" in out
    lines = out.splitlines()
    assert lines[1].split() == ["method", "case", "measure", "baseline", "now", "allowed"]
    assert any(line.split()[:4] == ["st", "certified-round-c4-s2", "distance_mm", "0.000e+00"] for line in lines)
    assert any(line.split()[:4] == ["ipopt", "hard-half-c3-s20", "certified_share", "1.000e+00"] for line in lines)


def test_regress_bad_arguments_are_one_line_exit_2(tmp_path, capsys):
    missing = tmp_path / "none.json"
    assert main(["regress", "--baseline", str(missing)]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{}")
    assert main(["regress", "--baseline", str(tmp_path / "bad.json")]) == 2
    assert "expected a baseline written by st-opt regress --record" in capsys.readouterr().err
    assert main(["regress", "--record", str(tmp_path / "b.json"), "--cases", "nonsense"]) == 2
    assert "unknown family or case ['nonsense']" in capsys.readouterr().err
    assert main(["regress", "--record", str(tmp_path / "b.json"), "--methods", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_regress_flags_a_run_that_can_no_longer_be_made(tmp_path, capsys):
    path = tmp_path / "baseline.json"
    assert main(["regress", "--record", str(path), "--methods", "newton", "--cases", "certified-half-c2-s4"]) == 0
    data = json.loads(path.read_text())
    data["runs"][0]["case"] = "certified-gone"
    data["runs"].append(dict(data["runs"][0], case="certified-half-c2-s4", method="retired_solver"))
    path.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["regress", "--baseline", str(path)]) == 1
    out = capsys.readouterr().out
    assert "case 'certified-gone' is no longer among the reference cases" in out
    assert "method 'retired_solver' is no longer registered" in out
