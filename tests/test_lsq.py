"""The engine: bordered normal equations against closed forms, statistics, batches, failures."""
import numpy as np
import pytest

from closerange.exceptions import DatumDefectError, InputError
from closerange.lsq import Options, Termination, adjust

RNG = np.random.default_rng(7)


class Linear:
    """l = y - A x, conditions C x = w (linear, so one step is exact)."""

    title = "linear test problem"

    def __init__(self, A, y, C=None, w=None, p=None):
        self.A, self.y, self.C, self.w, self.p = A, y, C, w, p
        self.names = tuple(f"x{i}" for i in range(A.shape[-1]))

    def linearize(self, x):
        return self.y - np.einsum("...ij,...j->...i", self.A, x), self.A, self.p

    def conditions(self, x):
        if self.C is None:
            return None
        return np.einsum("...ij,...j->...i", self.C, x) - self.w, self.C


class Circle:
    """Fit a circle centre (a, b) and radius r: computed r - |p - (a, b)|, observed 0."""

    title = "circle"
    names = ("a", "b", "r")

    def __init__(self, pts):
        self.pts = pts

    def linearize(self, x):
        d = self.pts - x[..., None, :2]
        rho = np.linalg.norm(d, axis=-1)
        A = np.concatenate([d / rho[..., None], np.ones(rho.shape + (1,))], axis=-1)
        return rho - x[..., 2:3], A, None

    def conditions(self, x):
        return None


def _problem(n=12, u=5, c=2):
    A = RNG.normal(size=(n, u))
    C = RNG.normal(size=(c, u))
    x_true = RNG.normal(size=u)
    return A, C, x_true


def test_conditioned_solution_and_cofactor_match_closed_form():
    A, C, x_true = _problem()
    w = C @ x_true
    p = RNG.uniform(0.5, 2.0, A.shape[0])
    y = A @ x_true + RNG.normal(scale=0.1, size=A.shape[0])
    res = adjust(Linear(A, y, C, w, p), np.zeros(A.shape[1]))
    # closed form: x = N^-1 (g + C^T k), Q = N^-1 - N^-1 C^T (C N^-1 C^T)^-1 C N^-1
    N = A.T @ (p[:, None] * A)
    Ni = np.linalg.inv(N)
    g = A.T @ (p * y)
    k = np.linalg.solve(C @ Ni @ C.T, w - C @ Ni @ g)
    x = Ni @ (g + C.T @ k)
    Q = Ni - Ni @ C.T @ np.linalg.solve(C @ Ni @ C.T, C @ Ni)
    np.testing.assert_allclose(res.x, x, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(res.cofactor, Q, rtol=1e-10, atol=1e-13)
    v = A @ x - y
    assert res.vtpv == pytest.approx(v @ (p * v), rel=1e-12)
    assert res.redundancy == 12 - 5 + 2
    assert res.sigma0 == pytest.approx(np.sqrt(v @ (p * v) / 9), rel=1e-12)
    np.testing.assert_allclose(res.residuals, v, atol=1e-12)
    assert bool(res.converged) and res.iterations <= 2
    assert "converged" in str(res.termination)


def test_monte_carlo_sigma0_and_covariance():
    A, C, x_true = _problem(n=10, u=4, c=1)
    trials, sigma = 4000, 0.3
    y = A @ x_true + RNG.normal(scale=sigma, size=(trials, A.shape[0]))
    p = np.full(A.shape[0], 1 / sigma**2)
    res = adjust(Linear(A, y, C, C @ x_true, p), np.zeros((trials, A.shape[1])))
    assert res.x.shape == (trials, 4)
    # E(sigma0^2) = 1 with a priori weights; std of the mean ~ sqrt(2/r/trials) = 0.009
    assert 0.96 < np.mean(res.sigma0**2) < 1.04
    emp = np.cov(res.x.T)
    pred = res.cofactor[0]
    ratio = np.sqrt(np.diag(emp) / np.diag(pred))
    assert np.all((ratio > 0.95) & (ratio < 1.05)), ratio


def test_nonlinear_batch_equals_single_and_padding_is_ignored():
    t = RNG.uniform(0, 2 * np.pi, (6, 9))
    centre, radius = RNG.normal(size=(6, 2)) * 3, RNG.uniform(1, 4, 6)
    pts = centre[:, None] + radius[:, None, None] * np.stack([np.cos(t), np.sin(t)], -1)
    pts += RNG.normal(scale=0.01, size=pts.shape)
    start = np.concatenate([centre + 0.3, radius[:, None] * 1.2], axis=1)
    batch = adjust(Circle(pts), start)
    for k in range(6):
        one = adjust(Circle(pts[k]), start[k])
        np.testing.assert_allclose(batch.x[k], one.x, rtol=1e-12)
        assert batch.iterations[k] == one.iterations
        assert batch.sigma0[k] == pytest.approx(one.sigma0, rel=1e-10)
    # padding: a duplicated point with zero weight changes nothing
    padded = np.concatenate([pts[0], pts[0][:1] + 5.0])

    class Weighted(Circle):
        def linearize(self, x):
            l, A, _ = super().linearize(x)
            return l, A, np.r_[np.ones(9), 0.0]

    res = adjust(Weighted(padded), start[0])
    one = adjust(Circle(pts[0]), start[0])
    np.testing.assert_allclose(res.x, one.x, rtol=1e-12)
    assert res.n_observations == 9 and res.redundancy == 6


def test_singular_system_names_the_parameters():
    A = RNG.normal(size=(8, 3))
    A = np.concatenate([A, A[:, :1]], axis=1)  # x3 duplicates x0
    with pytest.raises(DatumDefectError, match=r"not determined: x0, x3"):
        adjust(Linear(A, RNG.normal(size=8)), np.zeros(4))
    # a condition that fixes the combination makes it regular
    C = np.array([[1.0, 0.0, 0.0, -1.0]])
    res = adjust(Linear(A, RNG.normal(size=8), C, np.zeros(1)), np.zeros(4))
    assert res.redundancy == 8 - 4 + 1


def test_singular_problem_in_a_batch_is_named():
    A = np.repeat(RNG.normal(size=(1, 8, 3)), 3, axis=0)
    A[2, :, 2] = 0.0
    with pytest.raises(DatumDefectError, match=r"problem 2;.*x2"):
        adjust(Linear(A, RNG.normal(size=(3, 8))), np.zeros((3, 3)))


def test_non_convergence_is_reported_not_raised():
    t = np.linspace(0, 6, 20)
    pts = np.stack([np.cos(t), np.sin(t)], -1) * 2.0 + [1.0, -1.0]
    res = adjust(Circle(pts), np.array([1.6, -0.4, 1.5]), Options(max_iterations=2))
    assert not res.converged
    assert res.iterations == 2
    assert np.isfinite(res.last_correction) and res.last_correction > 0
    assert "not converged after 2 iterations" in str(res.termination)
    assert res.termination_type is Termination.MAX_ITERATIONS and not res.termination_type.converged
    assert "not converged" in res.summary()
    full = adjust(Circle(pts), np.array([1.6, -0.4, 1.5]))
    assert full.converged
    np.testing.assert_allclose(full.x, [1.0, -1.0, 2.0], atol=1e-12)
    assert full.termination_type is Termination.CONVERGED and full.termination.startswith("converged: |dx|")


def test_summary_and_statistics_are_consistent():
    A, C, x_true = _problem()
    res = adjust(Linear(A, A @ x_true + 0.01, C, C @ x_true), np.zeros(5))
    s = res.statistics()
    assert s["redundancy"] == 9 and s["conditions"] == 2 and s["observations"] == 12
    text = res.summary()
    for label in ("observations", "unknowns", "conditions", "redundancy", "v^T P v", "sigma0", "termination"):
        assert label in text


@pytest.mark.parametrize("kwargs", [{"max_iterations": 0}, {"step_tolerance": -1.0}, {"max_iterations": 2.5}])
def test_bad_options(kwargs):
    with pytest.raises(InputError):
        Options(**kwargs)


def test_singular_problems_of_a_batch_can_be_flagged_instead():
    A = np.repeat(RNG.normal(size=(1, 8, 3)), 4, axis=0)
    A[1, :, 0] = 0.0  # problem 1 cannot determine x0
    y = RNG.normal(size=(4, 8))
    res = adjust(Linear(A, y), np.zeros((4, 3)), raise_singular=False)
    np.testing.assert_array_equal(res.singular, [False, True, False, False])
    np.testing.assert_array_equal(res.converged, [True, False, True, True])
    assert "singular normal equations" in res.termination[1]
    assert res.termination_type.shape == (4,) and list(res.termination_type) == [
        Termination.CONVERGED, Termination.SINGULAR, Termination.CONVERGED, Termination.CONVERGED]
    assert np.isnan(res.cofactor[1]).all() and np.isfinite(res.cofactor[[0, 2, 3]]).all()
    for k in (0, 2, 3):
        np.testing.assert_allclose(res.x[k], adjust(Linear(A[k], y[k]), np.zeros(3)).x, rtol=1e-12)


def test_the_termination_of_a_result_is_made_on_first_access():
    from closerange.lsq import Estimate, deferred

    made = []

    def text():
        made.append(1)
        return "converged"

    e = Estimate(sigma0=1.0, cov=None, cofactor=None, residuals=None, iterations=1, converged=True,
                 termination=deferred(text), adjustment=None)
    assert made == []
    assert e.termination == "converged" and e.termination == "converged" and made == [1]
    assert Estimate(1.0, None, None, None, 1, True, "given", None).termination == "given"
    import copy
    import pickle

    fresh = Estimate(1.0, None, None, None, 1, True, deferred(lambda: "made"), None)
    assert pickle.loads(pickle.dumps(fresh)).termination == "made" and copy.deepcopy(fresh).termination == "made"


def test_termination_type_of_a_batch_agrees_with_converged_and_the_text():
    t = np.linspace(0, 6, 20)
    pts = np.stack([np.cos(t), np.sin(t)], -1) * 2.0 + [1.0, -1.0]
    starts = np.array([[1.6, -0.4, 1.5], [1.0, -1.0, 2.0], [3.0, 2.0, 0.5]])  # one at the solution
    res = adjust(Circle(np.broadcast_to(pts, (3, 20, 2))), starts, Options(max_iterations=2))
    kinds = res.termination_type
    assert kinds.shape == (3,) and kinds.dtype == object
    for kind, converged, text in zip(kinds, res.converged, res.termination):
        assert kind.converged == bool(converged)
        assert text.startswith({Termination.CONVERGED: "converged:",
                                Termination.MAX_ITERATIONS: "not converged after 2 iterations"}[kind])
    assert kinds[1] is Termination.CONVERGED and kinds[0] is Termination.MAX_ITERATIONS
    from closerange.lsq import Estimate
    assert Estimate(1.0, None, None, None, 0, True, "linear", None).termination_type is Termination.LINEAR
