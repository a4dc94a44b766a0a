"""The public registry: user-registered solvers, name hygiene, options from ``run``'s signature, and the
safety net of the shared diagnostics (a frame measured beyond its solver's declared tolerance is never
reported solved)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt.solvers import get_solver, unregister


@pytest.fixture
def scene():
    return st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=5.0, n_frames=6, seed=2)


@pytest.fixture
def registered():
    """Register solver classes for one test and remove them afterwards."""
    names = []

    def add(cls, **kwargs):
        st_opt.register(cls, **kwargs)
        names.append(cls.name)
        return cls
    yield add
    for name in names:
        try:
            unregister(name)
        except st_opt.SolverNotFound:
            pass


def _ipopt_then(shift_mm):
    """A solver class that returns ipopt's answer moved by ``shift_mm`` along x, claiming success."""
    class Shifted(st_opt.Solver):
        name = "Shifted_IPOPT"                       # mixed case on purpose: the registry lower-cases it
        supported_constraints = (st_opt.constraints.Constraint,)
        kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}

        def run(self, problem, shift=shift_mm):
            out = get_solver("ipopt").run(problem)
            out.joints = out.joints + np.array([shift, 0.0, 0.0])
            out.status = st_opt.Status.array(st_opt.Status.SOLVED, problem.n_frames)
            return out
    return Shifted


def test_public_names():
    for name in ("register", "Solver", "SolverOutput"):
        assert hasattr(st_opt, name) and name in st_opt.__all__


def test_a_shifted_non_kkt_point_claiming_success_is_demoted(scene, registered):
    """Moving every joint 5 mm keeps the bones (a rigid shift) but breaks stationarity: inaccurate, warned."""
    registered(_ipopt_then(5.0))
    with pytest.warns(RuntimeWarning, match=r"beyond the method's declared tolerance") as record:
        res = st_opt.solve(scene.problem(), "SHIFTED_ipopt")
    assert res.solver == "shifted_ipopt"
    assert all(s == st_opt.Status.INACCURATE for s in res.status) and not res.success
    assert np.all(res.kkt.stationarity > 1e-6) and np.all(res.kkt.feasibility < 1e-6)
    assert not res.certified.any()
    assert all(w.filename == __file__ for w in record)


def test_an_exact_answer_passes_the_safety_net(scene, registered):
    registered(_ipopt_then(0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = st_opt.solve(scene.problem(), "shifted_ipopt")
    assert res.success and all(s == st_opt.Status.SOLVED for s in res.status)


def test_a_violated_constraint_is_demoted_too(scene, registered):
    """A point off its bone lengths by 1 mm (the last bone stretched) fails relative feasibility."""
    class Stretched(st_opt.Solver):
        name = "stretched"
        supported_constraints = (st_opt.constraints.Constraint,)
        kkt_tolerance = {"stationarity": 1e2, "feasibility": 1e-6}      # only feasibility can fail here

        def run(self, problem):
            out = get_solver("newton").run(problem)
            out.joints[:, problem.skeleton.bones[-1]] += 1.0 / np.sqrt(3.0)
            return out
    registered(Stretched)
    with pytest.warns(RuntimeWarning, match="declared tolerance"):
        res = st_opt.solve(scene.problem(), "stretched")
    assert all(s == st_opt.Status.INACCURATE for s in res.status)
    assert np.all(res.kkt.relative_feasibility > 1e-6)


def test_a_taken_name_needs_replace(registered):
    class One(st_opt.Solver):
        name = "taken_name"

        def run(self, problem):
            raise NotImplementedError
    registered(One)

    class Two(One):
        pass
    with pytest.raises(st_opt.StOptError, match="'taken_name' is taken"):
        st_opt.register(Two)
    registered(Two, replace=True)
    assert type(get_solver("TAKEN_NAME")) is Two
    with pytest.raises(st_opt.StOptError, match="'st' is taken"):
        class St(st_opt.Solver):
            name = "ST"

            def run(self, problem):
                raise NotImplementedError
        st_opt.register(St)
    assert type(get_solver("st")).__module__ == "st_opt.solvers.closed_form"


def test_options_come_from_the_signature_of_run(scene, registered):
    class WithOptions(st_opt.Solver):
        name = "with_options"
        supported_constraints = (st_opt.constraints.BoneLengths,)

        def run(self, problem, steps=3, label="x"):
            return get_solver("st").run(problem, n_steps=steps)
    registered(WithOptions)
    assert WithOptions.defaults == {"steps": 3, "label": "x"}
    assert get_solver("st").defaults == {"n_steps": 3, "interpolation": "length", "fallback": "newton",
                                         "max_violation": 0.05}
    with pytest.raises(st_opt.UnsupportedError, match=r"unknown option\(s\) \['step'\]; expected some of "
                                                      r"\['label', 'steps'\]"):
        st_opt.solve(scene.problem(), "with_options", step=2)
    assert st_opt.solve(scene.problem(), "with_options", steps=1).success


@pytest.mark.parametrize("tolerance", [{"stationarity": 1e-6}, {"stationarity": -1.0, "feasibility": 1e-6},
                                       "tight"])
def test_a_malformed_tolerance_is_refused(tolerance):
    class Bad(st_opt.Solver):
        name = "bad_tolerance"
        kkt_tolerance = tolerance

        def run(self, problem):
            raise NotImplementedError
    with pytest.raises(st_opt.StOptError, match="kkt_tolerance"):
        st_opt.register(Bad)
    assert "bad_tolerance" not in st_opt.available_solvers()


def test_every_built_in_declares_its_tolerance():
    declared = {name: type(get_solver(name)).kkt_tolerance for name in st_opt.available_solvers()}
    for name in ("newton", "ipopt", "sqp", "lagrangian"):
        assert set(declared[name]) == {"stationarity", "feasibility"}, name
    for name in ("dlt", "ls", "st"):
        assert declared[name] is None, name
