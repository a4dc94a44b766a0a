"""User-written constraints and objective terms (``st_opt.constraints.Expression``, ``st_opt.objectives``):
solved by ipopt and sqp and checked against an independent solver (scipy's SLSQP on Eq. (4) written again in
numpy, with its own gradients); the structural cache key; errors.

Tolerances. SLSQP stops at a relative objective change of 1e-13 (measured: 40-70 iterations, joints within
3e-4 mm of ipopt, objectives within 3e-11 relative), so the checks are: joints within 1e-3 mm, and neither
st_opt method's objective above SLSQP's by more than 1e-9 relative. ipopt and sqp converge to 1e-11 / 1e-9
on their scaled KKT conditions, so their user constraints hold to far better than 1e-6 mm (equalities) and
their stationarity is below 1e-8 (measured 1e-17..1e-11).
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

import st_opt
from st_opt.constraints import Expression
from st_opt.solvers import ipopt as ipopt_module
from st_opt.testing import check_constraint

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=6.0, n_frames=2, seed=1)


def _eq4(X, P, x, w):
    """Eq. (4) and its gradient, in plain numpy (independent of st_opt's objective code)."""
    Xh = np.hstack([X, np.ones((len(X), 1))])
    h = np.einsum("cab,jb->cja", P, Xh)
    r = x * h[..., 2:3] - h[..., :2]
    D = x[..., :, None] * P[:, None, None, 2, :3] - P[:, None, :2, :3]          # d r / d X, (C, J, 2, 3)
    return float(np.einsum("cj,cjr,cjr->", w, r, r)), 2.0 * np.einsum("cj,cja,cjab->jb", w, r, D).ravel()


def _slsqp(scene, frame, start, extra):
    """The optimum by SLSQP: Eq. (4) subject to the bone lengths and the ``extra`` scipy constraints."""
    skel = scene.skeleton
    P, x, L = scene.projections, scene.keypoints[frame], np.broadcast_to(scene.bone_lengths, (2, skel.n_bones))[frame]
    w = np.ones(x.shape[:2])
    scale = _eq4(start, P, x, w)[0]
    k = np.arange(skel.n_bones)

    def bones(v):
        X = v.reshape(-1, 3)
        b = X[skel.bones] - X[skel.bone_parents]
        return (np.sum(b * b, axis=1) - L ** 2) / L ** 2

    def bones_jac(v):
        X = v.reshape(-1, 3)
        b = X[skel.bones] - X[skel.bone_parents]
        out = np.zeros((skel.n_bones, skel.n_joints, 3))
        out[k, skel.bones] += 2 * b
        out[k, skel.bone_parents] -= 2 * b
        return (out / (L ** 2)[:, None, None]).reshape(skel.n_bones, -1)
    res = minimize(lambda v: tuple(np.asarray(z) / scale for z in _eq4(v.reshape(-1, 3), P, x, w)), start.ravel(),
                   jac=True, method="SLSQP", constraints=[{"type": "eq", "fun": bones, "jac": bones_jac}] + extra,
                   options={"ftol": 1e-13, "maxiter": 500})
    assert res.success, res.message
    X = res.x.reshape(-1, 3)
    return X, _eq4(X, P, x, w)[0]


def _unit(skel, joint, axis):
    e = np.zeros((1, 3 * skel.n_joints))
    e[0, 3 * skel.joint_index(joint) + axis] = 1.0
    return e


def _check_against_slsqp(scene, problem, extra):
    start = st_opt.solve(scene.problem(), "st").joints
    for method in ("ipopt", "sqp"):
        res = st_opt.solve(problem, method)
        assert res.success, (method, res.status_counts())
        assert np.all(res.kkt.stationarity <= 1e-8), (method, res.kkt.stationarity)
        for f in range(problem.n_frames):
            X, f_ref = _slsqp(scene, f, start[f], extra(f))
            assert np.abs(res.joints[f] - X).max() <= 1e-3, method
            assert res.objective[f] <= f_ref * (1 + 1e-9), method
    return res


def test_user_equality_foot_on_the_floor(scene):
    skel = scene.skeleton
    ra = skel.joint_index("RAnkle")
    height = float(scene.joints[:, ra, 1].min())               # the plane y = height touches the lowest ankle
    floor = Expression(lambda X, n, d: ca.dot(X[ra, :].T, n) - d, params={"n": [0.0, 1.0, 0.0], "d": height},
                       name="RAnkle on the floor")
    problem = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                             constraints=[floor])
    free = st_opt.solve(scene.problem(), "newton").joints[:, ra, 1]
    assert np.all(np.abs(free - height) > 1.0)                  # the constraint moves the answer
    e = _unit(skel, "RAnkle", 1)
    res = _check_against_slsqp(scene, problem, lambda f: [
        {"type": "eq", "fun": lambda v: np.array([v[e[0].argmax()] - height]), "jac": lambda v: e}])
    assert np.abs(res.joints[:, ra, 1] - height).max() <= 1e-6
    assert np.all(res.kkt.violations["Expression('RAnkle on the floor')"] <= 1e-6)


def test_user_inequality_wrists_apart_per_frame(scene):
    """A one-sided inequality with a per-frame parameter: wrists 20 mm further apart than the truth's."""
    skel = scene.skeleton
    rw, lw = skel.joint_index("RWrist"), skel.joint_index("LWrist")
    apart = np.linalg.norm(scene.joints[:, rw] - scene.joints[:, lw], axis=-1) + 20.0
    wrists = Expression(lambda X, d: ca.sumsqr(X[rw, :] - X[lw, :]) - d * d, lower=0.0, upper=np.inf,
                        frame_params={"d": apart}, name="wrists apart")
    problem = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                             constraints=[wrists])

    def extra(f):
        def fun(v):
            X = v.reshape(-1, 3)
            return np.array([(np.sum((X[rw] - X[lw]) ** 2) - apart[f] ** 2) / apart[f] ** 2])

        def jac(v):
            X = v.reshape(-1, 3)
            out = np.zeros((skel.n_joints, 3))
            out[rw], out[lw] = 2 * (X[rw] - X[lw]), -2 * (X[rw] - X[lw])
            return out.reshape(1, -1) / apart[f] ** 2
        return [{"type": "ineq", "fun": fun, "jac": jac}]
    res = _check_against_slsqp(scene, problem, extra)
    dist = np.linalg.norm(res.joints[:, rw] - res.joints[:, lw], axis=-1)
    assert np.all(dist >= apart - 1e-6) and np.all(dist <= apart + 1e-3)      # active: held at the bound


def test_the_second_expression_never_reuses_the_first_ones_solver(scene):
    """Two Expressions of one class differing by a joint, then by a constant written into the expression:
    each is a different function, with its own key and compiled NLP, and each result meets its own constraint."""
    skel = scene.skeleton
    base = st_opt.solve(scene.problem(), "newton").joints
    results = []
    for joint, offset in (("RAnkle", 30.0), ("LAnkle", 30.0), ("LAnkle", 80.0)):
        j = skel.joint_index(joint)
        target = float(base[:, j, 1].min()) - offset
        c = Expression(lambda X, j=j, target=target: X[j, 1] - target, name=f"{joint} at {offset}")
        problem = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                                 constraints=[c])
        n_before = len(ipopt_module._CACHE)
        for method in ("ipopt", "sqp"):
            res = st_opt.solve(problem, method)
            assert res.success and np.abs(res.joints[:, j, 1] - target).max() <= 1e-6, (joint, offset, method)
            assert np.all(res.kkt.stationarity <= 1e-8)
        results.append((problem.constraints[-1].key(), len(ipopt_module._CACHE) - n_before))
    keys = [k for k, _ in results]
    assert len(set(keys)) == 3                                   # three functions, three keys
    assert all(new == 1 for _, new in results)                   # each built its own compiled NLP


def test_parameters_are_data_and_share_the_compiled_solver(scene):
    skel = scene.skeleton
    j = skel.joint_index("Nose")
    keys = []
    for height in (1500.0, 1450.0):
        c = Expression(lambda X, y: X[j, 1] - y, params={"y": height})
        problem = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                                 constraints=[c])
        res = st_opt.solve(problem, "ipopt")
        assert np.abs(res.joints[:, j, 1] - height).max() <= 1e-6
        keys.append((problem.constraints[-1].key(), len(ipopt_module._CACHE)))
    assert keys[0] == keys[1]                                    # same key; no new compiled NLP for new data


def test_derived_numerics_of_an_expression(scene):
    """An Expression's residual, Jacobian, Hessian, violation, batching and key: st_opt.testing.check_constraint
    (its tolerances: central differences to 1e-6 of each row, and so on)."""
    fn = lambda X: ca.vertcat(ca.sumsqr(X[3, :] - X[12, :]), ca.sin(X[0, 0] / 100.0) * X[5, 2])
    check_constraint(Expression(fn, upper=np.inf), scene.problem())
    check_constraint(st_opt.objectives.Expression(lambda X, w: w * ca.sumsqr(X[6, :]), params={"w": 1e-2}),
                     scene.problem())


def test_closed_forms_refuse_expressions_and_name_the_solvers_that_can(scene):
    c = Expression(lambda X: X[0, 1])
    problem = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                             constraints=[c])
    for method in ("st", "newton", "sdp", "lagrangian"):
        with pytest.raises(st_opt.UnsupportedError, match=r"Expression.*\['ipopt', 'sqp'\]"):
            st_opt.solve(problem, method)


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(fn=lambda X: X[0, 0] / undefined_name), "fn\\(X\\) failed on the symbolic joints: NameError"),  # noqa: F821
    (dict(fn=lambda X: "up"), "must return a CasADi expression"),
    (dict(fn=lambda X: ca.vertcat(X[0, 0], X[1, 0]), lower=[0.0, 1.0, 2.0]), "lower: expected a number or 2 values"),
    (dict(fn=lambda X: X[0, 0], lower=1.0, upper=0.0), "expected lower <= upper"),
    (dict(fn=lambda X: X[0, 0] - ca.SX.sym("free")), "neither the joints nor declared parameters"),
    (dict(fn=lambda X, y: X[0, 0] - y, frame_params={"y": np.zeros(5)}), "leading frame axis of 2"),
    (dict(fn=lambda X, y: X[0, 0], params={"y": np.zeros((2, 2, 2))}), "at most 2 axes"),
    (dict(fn=lambda X, y: X[0, 0], params={"y": [np.nan]}), "expected finite values"),
    (dict(fn=lambda X, shared: X[0, 0], params={"shared": 1.0}), "not 'shared'"),
    (dict(fn=3.0), "fn: expected a callable"),
])
def test_bad_expressions_are_clear_errors(scene, kwargs, fragment):
    with pytest.raises(st_opt.ProblemError, match=fragment):
        st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, constraints=[Expression(**kwargs)])


def test_robust_pixel_loss_resists_outliers():
    """Huber on the pixel error against 10% gross outliers with 6 cameras, by ipopt. The must-show figure of
    the issue (at most half the MPJPE of the default objective) is measured by
    ``python benchmarks/bench_objectives.py``; here a smaller case, with the same direction and a margin."""
    scene = st_opt.synthetic.scene(n_cameras=6, layout="round", sigma=4.0, n_frames=12, seed=4)
    rng = np.random.default_rng(4)
    x, _ = st_opt.synthetic.add_outliers(scene.keypoints, scene.skeleton, 0.10, rng)
    plain = st_opt.Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths)
    huber = st_opt.Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths,
                           objective=st_opt.objectives.Reprojection(loss="huber", f_scale=5.0))
    a, b = st_opt.solve(plain, "ipopt"), st_opt.solve(huber, "ipopt")
    assert b.success and np.all(b.kkt.stationarity <= 1e-8)
    err = lambda r: st_opt.metrics.mpjpe(r.joints, scene.joints)
    assert err(b) <= 0.5 * err(a), (err(b), err(a))
