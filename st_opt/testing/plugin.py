"""The pytest plugin of st_opt: installing st_opt makes these fixtures available in any project's tests.

Registered under the ``pytest11`` entry point (``pyproject.toml``), so pytest loads it by itself
(``-p no:st_opt`` turns it off). Loading it imports st_opt (measured 0.45 s on top of pytest's own
start-up on a 2-core VM: ``python -c "import st_opt"`` against ``python -c "import pytest"``).

Fixtures
--------
``virtual_scene``
    A factory of seeded virtual scenes: ``virtual_scene(n_cameras=4, layout="round", sigma=4.0,
    n_frames=20, seed=0)`` returns a :class:`st_opt.synthetic.VirtualScene` (its ``problem()``, truth
    ``joints`` in mm, ``keypoints`` in px). The same arguments give the same scene, always.
``reference_case``
    Parametrised over the reference cases (:func:`st_opt.testing.reference_cases`; ids are the case
    names). ``@pytest.mark.st_opt_cases("certified", "constrained")`` selects families or names.
``kkt_solve``
    ``kkt_solve(problem, method, stationarity=None, feasibility=None, **options)`` runs
    ``st_opt.solve(problem, method, **options)``, asserts :func:`st_opt.testing.assert_kkt` on the
    result (the method's declared ``kkt_tolerance`` unless given) and returns the result.
"""

from __future__ import annotations

import pytest

MARKER = "st_opt_cases"


def pytest_configure(config):
    config.addinivalue_line("markers", f"{MARKER}(*families_or_names): the reference cases the reference_case fixture "
                                       f"runs over (families: official, certified, hard, constrained; default: all)")


def pytest_generate_tests(metafunc):
    if "reference_case" not in metafunc.fixturenames:
        return
    definitions = getattr(metafunc, "_arg2fixturedefs", {}).get("reference_case") or ()
    if definitions and getattr(definitions[-1], "func", None) is not reference_case.__wrapped__:
        return                                      # a fixture of the user's own by that name wins
    from .cases import reference_cases
    marker = metafunc.definition.get_closest_marker(MARKER)
    cases = reference_cases(*(marker.args if marker else ()))
    metafunc.parametrize("reference_case", cases, ids=[c.name for c in cases], indirect=True)


@pytest.fixture
def reference_case(request):
    """One reference case (parametrised by :func:`pytest_generate_tests`; see the module documentation)."""
    return request.param


@pytest.fixture(scope="session")
def virtual_scene():
    """A factory of seeded virtual scenes (see the module documentation)."""
    from .. import synthetic

    def make(n_cameras: int = 4, layout: str = "round", sigma: float = 4.0, n_frames: int = 20, seed: int = 0,
             distance: float = 2000.0):
        return synthetic.scene(n_cameras=n_cameras, layout=layout, sigma=sigma, n_frames=n_frames, seed=seed,
                               distance=distance)
    return make


@pytest.fixture
def kkt_solve():
    """Solve and assert the KKT conditions (see the module documentation)."""
    from ..drivers import solve
    from .assertions import assert_kkt

    def run(problem, method: str, stationarity: float | None = None, feasibility: float | None = None, **options):
        result = solve(problem, method, **options)
        assert_kkt(result, stationarity, feasibility)
        return result
    return run
