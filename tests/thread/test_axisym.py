"""The shared thread geometry (jaxvisco/thread/_axisym.py) against closed forms that do not
go through it (issue 38): methods I, II and the equilibrium all use these functions, so
comparing the methods cannot catch a bug here. Each reference is exact; the tolerances are
round-off (1e-12 on O(1) values)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvisco.thread import _axisym as ax

TOL = 1e-12


@pytest.mark.parametrize("R", [0.4, 2.5])
def test_sphere_curvature_normal_and_tangent(R):
    """The sphere r = R sin s, z = -R cos s in a non-uniform parameter xi (s = xi + 0.3
    xi^2): twice the mean curvature is 2/R everywhere, the outward normal (r, z)/R, the
    tangent (cos s, sin s) (along increasing z). Both curvature terms carry weight here:
    dividing the second by ell instead of ell^3 is off by a factor ell^2."""
    xi = jnp.linspace(0.2, 2.0, 9)
    s, s1, s2 = xi + 0.3 * xi**2, 1 + 0.6 * xi, 0.6 * jnp.ones_like(xi)
    r, z = R * jnp.sin(s), -R * jnp.cos(s)
    r_xi, z_xi = R * jnp.cos(s) * s1, R * jnp.sin(s) * s1
    r_xixi = -R * jnp.sin(s) * s1**2 + R * jnp.cos(s) * s2
    z_xixi = R * jnp.cos(s) * s1**2 + R * jnp.sin(s) * s2
    (nr, nz), (tr, tz), kappa = ax.surface_frame(r, r_xi, r_xixi, z_xi, z_xixi)
    np.testing.assert_allclose(kappa, 2 / R, rtol=TOL)
    np.testing.assert_allclose(nr, r / R, atol=TOL)
    np.testing.assert_allclose(nz, z / R, atol=TOL)
    np.testing.assert_allclose(tr, jnp.cos(s), atol=TOL)
    np.testing.assert_allclose(tz, jnp.sin(s), atol=TOL)


def test_graph_curvature_of_a_wavy_cylinder():
    """r = h(z) = 1 + a cos(k z): twice the mean curvature is the textbook
    1/(h sqrt(1 + h'^2)) - h''/(1 + h'^2)^(3/2) (azimuthal plus meridional), written here
    from h directly; a cylinder (a = 0) has 1/h."""
    z = jnp.linspace(0.0, 2 * jnp.pi, 17)
    for a, k in ((0.0, 0.5), (0.3, 0.5), (0.2, 2.0)):
        h = 1 + a * jnp.cos(k * z)
        hz, hzz = -a * k * jnp.sin(k * z), -a * k**2 * jnp.cos(k * z)
        want = 1 / (h * jnp.sqrt(1 + hz**2)) - hzz / (1 + hz**2) ** 1.5
        np.testing.assert_allclose(ax.graph_curvature(h, hz, hzz), want, rtol=TOL)


def test_traction_balance_of_analytic_stress_states():
    """A sphere at rest holds the pressure 2/R (Laplace): sigma = -p I with p = kappa gives a
    zero normal and tangential balance; a pure shear stress tau in the (r, z) plane has the
    traction t . sigma . n = tau (n_r t_z + n_z t_r) and normal part 2 tau n_r n_z."""
    s = jnp.linspace(0.3, 2.8, 7)
    R = 1.7
    normal, tangent = (jnp.sin(s), -jnp.cos(s)), (jnp.cos(s), jnp.sin(s))
    p = 2 / R
    o = jnp.zeros_like(s)
    fn, ft = ax.traction_balance(-p + o, o, o, -p + o, normal, tangent, 2 / R + o)
    np.testing.assert_allclose(fn, 0.0, atol=TOL)
    np.testing.assert_allclose(ft, 0.0, atol=TOL)
    tau = 0.8
    fn, ft = ax.traction_balance(o, tau + o, tau + o, o, normal, tangent, o)
    (nr, nz), (tr, tz) = normal, tangent
    np.testing.assert_allclose(fn, 2 * tau * nr * nz, atol=TOL)
    np.testing.assert_allclose(ft, tau * (nr * tz + nz * tr), atol=TOL)


def _graph_mesh():
    """A 7 x 5 graph mesh r = h(xi) eta, z = xi with a wavy h, every array full-shaped."""
    xi, eta = jnp.meshgrid(jnp.linspace(0.0, 2 * jnp.pi, 7), jnp.linspace(0.0, 1.0, 5),
                           indexing="ij")
    h, h_xi = 1 + 0.3 * jnp.cos(xi / 2), -0.15 * jnp.sin(xi / 2)
    return xi, eta, h, h_xi


def test_velocity_gradient_of_uniaxial_extension_on_a_curved_mesh():
    """v = rate (-r/2, z) on the graph mapping r = h(xi) eta, z = xi with a wavy h: the
    chain rule (d/dr = (1/h) d/deta, d/dz = d/dxi - (eta h_xi / h) d/deta) gives
    L = rate diag(-1/2, 1, -1/2) at every node, the hoop entry v_r/r included, on the axis
    as its limit."""
    xi, eta, h, h_xi = _graph_mesh()
    rate = 1.3
    r = h * eta
    vr = -rate * r / 2
    L = ax.graph_gradient(vr, -rate * eta * h_xi / 2, -rate * h / 2,
                          rate + 0 * r, 0 * r, h, h_xi, eta)
    want = np.diag([-rate / 2, rate, -rate / 2])
    np.testing.assert_allclose(np.moveaxis(np.asarray(L), (0, 1), (-2, -1)),
                               np.broadcast_to(want, r.shape + (3, 3)), atol=TOL)


@pytest.mark.parametrize("gamma", [0.7, -1.4])
def test_conformation_from_labels_is_the_finger_tensor_of_a_shear(gamma):
    """The axisymmetric shear x = (R, Z + gamma R) seen on a curved graph mesh: its labels
    X = (r, z - gamma r) give F^-1 = grad X = [[1, 0], [-gamma, 1]] (hoop 1), and the
    conformation is the Finger tensor B = F F^T = [[1, gamma], [gamma, 1 + gamma^2]] for
    a = 1 and F^-T F^-1 = [[1 + gamma^2, -gamma], [-gamma, 1]] for a = -1. A shear is where
    B and C = F^T F differ: [[1 + gamma^2, gamma], [gamma, 1]]."""
    xi, eta, h, h_xi = _graph_mesh()
    r = h * eta
    # X_R = r and X_Z = z - gamma r, the latter through its derivatives only
    Finv = ax.graph_gradient(r, eta * h_xi, h, 1 - gamma * eta * h_xi, -gamma * h, h, h_xi,
                             eta)
    at = np.moveaxis(np.asarray(Finv), (0, 1), (-2, -1))
    np.testing.assert_allclose(at, np.broadcast_to(
        np.array([[1, 0, 0], [-gamma, 1, 0], [0, 0, 1.0]]), at.shape), atol=TOL)
    one = Finv[:, :, 3, 2]  # a node off the axis
    B = ax.deformation_conformation(one, upper=True)
    np.testing.assert_allclose(B, [[1, gamma, 0], [gamma, 1 + gamma**2, 0], [0, 0, 1]],
                               atol=TOL)
    Bl = ax.deformation_conformation(one, upper=False)
    np.testing.assert_allclose(Bl, [[1 + gamma**2, -gamma, 0], [-gamma, 1, 0], [0, 0, 1]],
                               atol=TOL)


def test_conformation_of_a_stretch_with_hoop_strain():
    """Uniaxial stretch x = (R / sqrt(s), s Z) (volume kept): F = diag(1/sqrt(s), s,
    1/sqrt(s)) in (r, z, theta), so B = diag(1/s, s^2, 1/s) and F^-T F^-1 = diag(s, 1/s^2,
    s); the hoop stretch r/R enters through X_R / r."""
    s = 2.2
    Finv = jnp.diag(jnp.array([jnp.sqrt(s), 1 / s, jnp.sqrt(s)]))
    np.testing.assert_allclose(ax.deformation_conformation(Finv, upper=True),
                               np.diag([1 / s, s**2, 1 / s]), rtol=TOL)
    np.testing.assert_allclose(ax.deformation_conformation(Finv, upper=False),
                               np.diag([s, 1 / s**2, s]), rtol=TOL)
    np.testing.assert_allclose(ax.inverse(Finv) @ Finv, np.eye(3), atol=TOL)
