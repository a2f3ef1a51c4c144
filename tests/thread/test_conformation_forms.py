"""How method I carries the conformation at high Weissenberg number: A itself, its square root
``b`` (A = b b) or its logarithm ``Psi`` (A = exp(Psi)). The maps against independent
references (the matrix exponential, the square of the matrix), the three forms against each
other on one scene (they discretise one problem), and the elasto-capillary thread they are for.
"""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco.thread import _eulerian as eu
from jaxvisco.thread._axisym import conformation_of, conformation_variable


def _spd(n, seed):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, 2, 2))
    M = M @ M.transpose(0, 2, 1) + 0.05 * np.eye(2)
    return np.stack([M[:, 0, 0], M[:, 0, 1], M[:, 1, 1], rng.uniform(0.2, 5.0, n)], -1)


def _block(v):
    return np.stack([np.stack([v[..., 0], v[..., 1]], -1), np.stack([v[..., 1], v[..., 2]], -1)],
                    -2)


def test_the_log_map_is_the_matrix_exponential():
    """Against jax.scipy.linalg.expm (Pade with scaling and squaring) on random symmetric
    blocks, including nearly isotropic ones where the closed form switches to its series:
    agreement to 1e-13 relative (round-off of both)."""
    rng = np.random.default_rng(1)
    Psi = rng.normal(scale=2.0, size=(40, 4))
    Psi[:10, 1] = 1e-5 * rng.normal(size=10)  # d^2 below 1e-6: the series branch
    Psi[:10, 2] = Psi[:10, 0] + 1e-5 * rng.normal(size=10)
    A = np.asarray(conformation_of(jnp.asarray(Psi), "log"))
    ref = np.asarray(jax.vmap(jsl.expm)(jnp.asarray(_block(Psi))))
    np.testing.assert_allclose(_block(A), ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(A[:, 3], np.exp(Psi[:, 3]), rtol=1e-15)


def test_the_maps_invert_and_their_derivatives_are_finite_at_rest():
    """``conformation_variable`` (eigen-decomposition) inverts both maps to round-off; at rest
    (A = I, an isotropic Psi = 0 where d = 0) the derivative of exp is the identity and that of
    b -> b b is 2 I, with no NaN from the square root in the closed form."""
    A = _spd(30, 2)
    for form in ("sqrt", "log"):
        v = conformation_variable(A, form)
        np.testing.assert_allclose(np.asarray(conformation_of(jnp.asarray(v), form)), A,
                                   rtol=1e-12, atol=1e-13)
    for form, rest, slope in (("log", np.zeros(4), 1.0), ("sqrt", np.array([1., 0, 1, 1]), 2.0)):
        J = np.asarray(jax.jacfwd(lambda v, f=form: conformation_of(v, f))(jnp.asarray(rest)))
        # the rz row: d A_rz / d v_rz = 1 for exp at 0, (b_rr + b_zz) = 2 for the square
        np.testing.assert_allclose(J, slope * np.eye(4), atol=1e-15)


def test_bad_polymer_field_is_refused():
    with pytest.raises(ValueError, match="polymer_field must be one of"):
        eu.Scene(jv.OldroydB(0.1, 5.0, 0.79), n_xi=21, n_eta=5, polymer_field="cholesky")


def test_the_three_forms_discretise_one_problem():
    """Oldroyd-B at lam = 5 (G = 0.1, 31 x 6, fixed steps to t = 8): the thread from A, from
    b and from Psi. The forms differ only in what is interpolated between the nodes, so they
    agree to well below the time-step error of the direct form (its change from dt = 0.2 to
    0.4: 5.7e-4 in h, 1.3e-2 in A). Measured differences from the direct form: 1.4e-5 (sqrt)
    and 2.4e-5 (log) in h, 1.0e-3 and 1.9e-3 in A; the bound is a quarter of the time-step
    error."""
    mat = jv.OldroydB(0.1, 5.0, 0.79)

    def state(field, dt):
        run = eu.collapse(mat, eps=0.2, n_xi=31, n_eta=6, dt=dt, t_end=8.0, rtol=None,
                          polymer_field=field)
        assert run.status == "completed", run.message
        assert run.scene.polymer_field == field
        st = run.state()  # its A is the conformation, whatever the variable carried
        return np.asarray(st.h), np.asarray(st.A)

    hA, AA = state("conformation", 0.2)
    hA2, AA2 = state("conformation", 0.4)
    dh, dA = np.max(np.abs(hA2 - hA)), np.max(np.abs(AA2 - AA))
    for field in ("sqrt-conformation", "log-conformation"):
        h, A = state(field, 0.2)
        assert np.max(np.abs(h - hA)) < 0.25 * dh, field
        assert np.max(np.abs(A - AA)) < 0.25 * dA, field


def _odd_even(f):
    """The size of the odd-even mode of a sequence relative to the sequence: the largest
    undivided fourth difference over the largest value (O(dz^4) on a smooth field)."""
    d4 = f[4:] - 4 * f[3:-1] + 6 * f[2:-2] - 4 * f[1:-3] + f[:-4]
    return float(np.max(np.abs(d4)) / np.max(np.abs(f)))


def test_the_elasto_capillary_thread_thins_at_the_entov_hinch_rate():
    """The scene of Turkoz et al. 2018 and Eggers, Herrada & Snoeijer 2020 (De = 60, total
    Oh 3.16, solvent fraction 0.25: eta_s = 0.79, G = 0.0395, lam = 60, eps = 0.05) on the
    moving mesh, 101 x 9, with log-conformation, to t = 330 (about 20 s on 2 cores).

    Once the thread has formed, h_min decays like exp(-t / (3 lam)) (Entov & Hinch 1997). The
    fit of ln h_min over 0.05 < h_min < 0.2 gives 1.026 / (3 lam); the local rate approaches
    1/(3 lam) from above (``benchmarks/thinning.py``: 1.018 over 1.7 decades on 401 points), so
    the bound is 5%. Along the thread the conformation has no odd-even mode: the fourth
    difference of A_zz on the surface is 0.105 of A_zz (an alternation of 0.7%); without the
    upwind bias of its advection (``MovingMesh(upwind=0)``) it is 3.7 (23%, and the run
    breaks at t = 333). The bound, 0.32, is an alternation of 2%."""
    lam = 60.0
    mat = jv.OldroydB(G=0.0395, lam=lam, eta_s=0.79)
    run = jv.collapse(mat, eps=0.05, n_xi=101, n_eta=9, mesh="moving", t_end=330.0,
                      polymer_field="log-conformation", energy_rtol=None)
    assert run.status == "completed", run.message
    t, h = np.asarray(run.history["t"]), np.asarray(run.history["h_min"])
    sel = (h < 0.2) & (h > 0.05)
    assert sel.sum() > 50 and h[sel].max() / h[sel].min() > 3.5
    rate = -np.polyfit(t[sel], np.log(h[sel]), 1)[0]
    assert rate * 3 * lam == pytest.approx(1.0, abs=0.05)
    st = run.state()
    thread = st.h < 1.2 * st.h.min()
    assert thread.sum() > 50
    assert _odd_even(st.A[thread, -1, 2]) < 16 * 0.02
