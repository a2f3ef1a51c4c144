"""Hand mutations of physics lines, each run against the default tests that should catch it
(issue 38): a mutation is *killed* when a test fails, *survived* when they all pass. Each is
applied in a temporary git worktree of HEAD (the working tree is never touched), whose
package the tests import (checked). Writes benchmarks/results/mutations.json.

    python benchmarks/mutations.py [--only NAME ...] [--workers 2]

A mutation tool (mutmut, cosmic-ray) mutates every operator of a module and runs the suite
per mutant: on these modules that is hundreds of mutants times minutes of compiling each, so
this list is curated instead: the physics lines whose errors comparisons between the methods
cannot see, and the four of the issue first.
"""

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
THREAD = ["tests/thread", "tests/solver", "tests/cli/test_defaults.py"]
MATERIALS = ["tests/materials", "tests/rheometry"]
MESH = ["tests/thread/test_moving_mesh.py", "tests/solver/test_local.py"]
FORMS = ["tests/thread/test_conformation_forms.py"]
SLENDER = ["tests/thread/test_slender.py"]
THINNING_FIT = ["tests/fitting/test_thinning.py"]
SWEEP = ["tests/cli/test_sweep.py"]
BDF = ["tests/solver/test_bdf.py"]
HOMOGENEOUS = ["tests/thread/test_homogeneous_limit.py"]

# name: (file, the line as it is, the mutated line, the tests that should catch it)
MUTATIONS = {
    # the four of issue 38
    "eulerian: A La for A La^T": (
        "jaxvisco/thread/_eulerian.py",
        "rate = La @ At3 + At3 @ jnp.swapaxes(La, -1, -2)",
        "rate = La @ At3 + At3 @ La", THREAD),
    "eulerian: surface slope sign in the stress condition": (
        "jaxvisco/thread/_eulerian.py",
        "nvec, tvec, kappa = surface_frame(h, hx, hxx, 1.0, 0.0)",
        "nvec, tvec, kappa = surface_frame(h, -hx, hxx, 1.0, 0.0)", THREAD),
    "axisym: C = F^T F for B = F F^T": (
        "jaxvisco/thread/_axisym.py",
        "return inverse(Finv) @ inverse(Finv).T",
        "return inverse(Finv).T @ inverse(Finv)", THREAD),
    "axisym: second curvature term over ell for ell^3": (
        "jaxvisco/thread/_axisym.py",
        "kappa = z_xi / (r * ell) + (r_xi * z_xixi - z_xi * r_xixi) / ell**3",
        "kappa = z_xi / (r * ell) + (r_xi * z_xixi - z_xi * r_xixi) / ell", THREAD),
    # more lines of the shared layer and of the methods
    "axisym: normal's sign": (
        "jaxvisco/thread/_axisym.py", "nr, nz = z_xi / ell, -r_xi / ell",
        "nr, nz = z_xi / ell, r_xi / ell", THREAD),
    "axisym: hoop term of the gradient": (
        "jaxvisco/thread/_axisym.py",
        "hoop = jnp.where(axis, frr, fr / jnp.where(axis, 1.0, r))",
        "hoop = jnp.where(axis, frr, 0.5 * fr / jnp.where(axis, 1.0, r))", THREAD),
    "axisym: chain rule's metric term": (
        "jaxvisco/thread/_axisym.py", "frr, frz = fr_eta / r_eta, fr_xi - s * fr_eta",
        "frr, frz = fr_eta / r_eta, fr_xi + s * fr_eta", THREAD),
    "axisym: tangential traction": (
        "jaxvisco/thread/_axisym.py", "return t_r * nr + t_z * nz + kappa, t_r * tr + t_z * tz",
        "return t_r * nr + t_z * nz + kappa, t_r * tr - t_z * tz", THREAD),
    "eulerian: hoop stress in the radial momentum": (
        "jaxvisco/thread/_eulerian.py",
        "div_r = T_r[..., 0] + T_z[..., 1] + (T[..., 0] - T[..., 3]) / rI",
        "div_r = T_r[..., 0] + T_z[..., 1] + (T[..., 0] + T[..., 3]) / rI", THREAD),
    "eulerian: kinematic condition": (
        "jaxvisco/thread/_eulerian.py", "kinematic = ht + w[:, S] * hx - ur[:, S]",
        "kinematic = ht - w[:, S] * hx - ur[:, S]", THREAD),
    "eulerian: relaxation halved at finite lam": (
        "jaxvisco/thread/_eulerian.py", "rate = rate + mode.relaxation_rate(At3)",
        "rate = rate + 0.5 * mode.relaxation_rate(At3)", THREAD),
    "eulerian: solvent stress 2 eta_s D -> eta_s L": (
        "jaxvisco/thread/_eulerian.py", "T = T + material.eta_s * (L + L.T)",
        "T = T + material.eta_s * (L + L)", THREAD),
    "mixed: velocity from the map, F . X_n,t's sign": (
        "jaxvisco/thread/_mixed.py",
        'rel_z = zt - (F[..., 1, 0] * Rt + F[..., 1, 1] * Zt) - d["vz"]',
        'rel_z = zt - (F[..., 1, 0] * Rt - F[..., 1, 1] * Zt) - d["vz"]', THREAD),
    "mixed: mesh velocity dropped from the advection": (
        "jaxvisco/thread/_mixed.py", 'wr, wz = dI["vr"] - rt[:, I], dI["vz"] - zt',
        'wr, wz = dI["vr"], dI["vz"] - zt', THREAD),
    "equilibrium: surface shear stress from P F^T": (
        "jaxvisco/thread/_equilibrium.py", "s_rz = (Ps[:, 0] * zR + Ps[:, 1] * zZ) / Js",
        "s_rz = (Ps[:, 0] * zR - Ps[:, 1] * zZ) / Js", THREAD),
    "equilibrium: hoop term of the axial balance": (
        "jaxvisco/thread/_equilibrium.py", "E_z = dR[..., 2] + dZ[..., 3] + P[..., 2] / RI",
        "E_z = dR[..., 2] + dZ[..., 3] - P[..., 2] / RI", THREAD),
    "diagnostics: viscous dissipation 2 eta D:D -> eta D:D": (
        "jaxvisco/thread/_eulerian.py",
        '"viscous_dissipation": dV(2 * material.eta_s * jnp.sum(D * D, axis=(-2, -1))),',
        '"viscous_dissipation": dV(material.eta_s * jnp.sum(D * D, axis=(-2, -1))),', THREAD),
    "diagnostics: method II's elastic energy halved": (
        "jaxvisco/thread/_mixed.py",
        'out["elastic"] = dV(material.energy(_conformation3(scene, d)))',
        'out["elastic"] = dV(0.5 * material.energy(_conformation3(scene, d)))', THREAD),
    # the moving axial mesh (issue 31)
    "mesh: ALE velocity's sign": (
        "jaxvisco/thread/_eulerian.py", 'w = uz - d["zm_t"][:, None] if moving else uz',
        'w = uz + d["zm_t"][:, None] if moving else uz', MESH),
    "mesh: chain rule's second derivative over Z_xi": (
        "jaxvisco/thread/_mesh.py", 'd[f + "_xx"] = (d[f + "_xx"] - zbb * fz) / zb**2',
        'd[f + "_xx"] = (d[f + "_xx"] - zbb * fz) / zb', MESH),
    "mesh: equidistribution without M_xi Z_xi": (
        "jaxvisco/thread/_mesh.py",
        'R_z = jnp.where(end, d["zm"] - ends, d["M"] * d["zm_xx"] + d["M_x"] * d["zm_x"])',
        'R_z = jnp.where(end, d["zm"] - ends, d["M"] * d["zm_xx"])', MESH),
    "mesh: method II's map velocity without Z_t": (
        "jaxvisco/thread/_mixed.py",
        'rel_z = zt - (F[..., 1, 0] * Rt + F[..., 1, 1] * Zt) - d["vz"]',
        'rel_z = -(F[..., 1, 0] * Rt + F[..., 1, 1] * Zt) - d["vz"]', MESH),
    # the conformation's forms (issue 32) and the slender-jet level (issue 33)
    "forms: exp map's off-diagonal with cosh": (
        "jaxvisco/thread/_axisym.py",
        "return jnp.stack([e * (c + s * q), e * s * rz, e * (c - s * q), jnp.exp(tt)], -1)",
        "return jnp.stack([e * (c + s * q), e * c * rz, e * (c - s * q), jnp.exp(tt)], -1)",
        FORMS),
    "forms: D(variable)/Dt taken for DA/Dt": (
        "jaxvisco/thread/_eulerian.py", "R = tensor(DAm) - rate", "R = tensor(Dvm) - rate",
        FORMS),
    "forms: conformation upwinding's sign": (
        "jaxvisco/thread/_eulerian.py",
        "Dv = Dv + _mesh.upwinding(scene.mesh, A_xxxx, w[..., None],",
        "Dv = Dv - _mesh.upwinding(scene.mesh, A_xxxx, w[..., None],", FORMS),
    "slender: Trouton factor 3 -> 1": (
        "jaxvisco/thread/_slender.py",
        'T, T_z = 3 * material.eta_s * vz, 3 * material.eta_s * d["v_xx"]',
        'T, T_z = material.eta_s * vz, material.eta_s * d["v_xx"]', SLENDER),
    "slender: tension's geometric term 2 h_z T / h -> h_z T / h": (
        "jaxvisco/thread/_slender.py",
        'momentum = d["v_t"] + w * vz + d["k_x"] - T_z - 2 * hz * T / h',
        'momentum = d["v_t"] + w * vz + d["k_x"] - T_z - hz * T / h', SLENDER),
    "slender: mass h v_z / 2 -> h v_z": (
        "jaxvisco/thread/_slender.py", 'mass = d["h_t"] + w * hz + 0.5 * h * vz',
        'mass = d["h_t"] + w * hz + h * vz', SLENDER),
    # the thinning experiment of the fits
    "thinning: the time origin's sign": (
        "jaxvisco/fitting/_thinning.py", "q = jnp.asarray(t) - t0", "q = jnp.asarray(t) + t0",
        THINNING_FIT),
    "thinning: h_min the largest radius": (
        "jaxvisco/fitting/_thinning.py", "h_min = jnp.min(h, axis=1)",
        "h_min = jnp.max(h, axis=1)", THINNING_FIT),
    "thinning: the filament from 1 + eps": (
        "jaxvisco/fitting/_thinning.py",
        "radius, _, _, _, success = rh._caber(model, s, 1.0, 1.0 - eps,",
        "radius, _, _, _, success = rh._caber(model, s, 1.0, 1.0 + eps,", THINNING_FIT),
    "window fit: lambda_E = -1 / (2 slope)": (
        "jaxvisco/fitting/_thinning.py", "lam = -1.0 / (3.0 * slope)",
        "lam = -1.0 / (2.0 * slope)", THINNING_FIT),
    # the batched sweeps
    "held run: the time goes on after a failure": (
        "jaxvisco/solver/_bdf.py", "jnp.where(ok, g, g_prev), jnp.where(ok, t + dt, t),",
        "jnp.where(ok, g, g_prev), t + dt,", BDF),
    "held run: the failed iterate kept": (
        "jaxvisco/solver/_bdf.py", "new = (jnp.where(ok, sol.u, u), jnp.where(ok, u, u_prev),",
        "new = (sol.u, jnp.where(ok, u, u_prev),", BDF),
    "beads: the lower col": (
        "jaxvisco/cli/_sweep.py", "out.append(h[i] / max(left_col, right_col))",
        "out.append(h[i] / min(left_col, right_col))", SWEEP),
    "beads: unresolved maxima counted": (
        "jaxvisco/cli/_sweep.py", "if min(i - left_at, right_at - i) >= min_points:",
        "if True:", SWEEP),
    # the laws as the thread carries them (the homogeneous-flow limit at the stagnation node)
    "eulerian: every mode relaxes by the first mode's law": (
        "jaxvisco/thread/_eulerian.py", "rate = rate + mode.relaxation_rate(At3)",
        "rate = rate + material.modes[0].relaxation_rate(At3) if n_modes > 1 else "
        "rate + mode.relaxation_rate(At3)", THREAD),
    "slender: no slip in the polymer's velocity gradient": (
        "jaxvisco/thread/_slender.py",
        "La = jax.vmap(lambda L: slip_velocity_gradient(L, material.a))(L)",
        "La = L", SLENDER + HOMOGENEOUS),
    # the material core
    "material: slip gradient's second term": (
        "jaxvisco/materials/_kinematics.py",
        "return 0.5 * (1.0 + a) * L - 0.5 * (1.0 - a) * L.T",
        "return 0.5 * (1.0 + a) * L + 0.5 * (1.0 - a) * L.T", MATERIALS),
    "material: Giesekus quadratic term's sign": (
        "jaxvisco/materials/_material.py", "return -(D + self.alpha * D @ D)",
        "return -(D - self.alpha * D @ D)", MATERIALS),
}


def _worktree(tmp: Path) -> Path:
    path = tmp / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(path), "HEAD"], cwd=ROOT,
                   check=True, capture_output=True)
    return path


def _run(tree: Path, tests, workers: int) -> tuple[int, str, float]:
    code = ("import jaxvisco, sys; from pathlib import Path; "
            f"assert Path(jaxvisco.__file__).resolve().is_relative_to(Path({str(tree)!r}))")
    subprocess.run([sys.executable, "-c", code], cwd=tree, check=True)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                        "-n", str(workers), *tests], cwd=tree, capture_output=True, text=True)
    failed = [ln for ln in r.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    # -x under xdist ends with "Interrupted" (exit code 2) after the first failure
    code = 1 if failed else r.returncode
    return code, (failed[0] if failed else r.stdout.strip().splitlines()[-1]), \
        time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "mutations.json"))
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tree = _worktree(Path(tmp))
        try:
            for name, (file, old, new, tests) in MUTATIONS.items():
                if args.only and name not in args.only:
                    continue
                path = tree / file
                text = path.read_text()
                assert text.count(old) == 1, (name, "the line is not there once")
                path.write_text(text.replace(old, new))
                try:
                    code, what, wall = _run(tree, tests, args.workers)
                finally:
                    path.write_text(text)
                status = "killed" if code == 1 else "survived" if code == 0 else f"error {code}"
                rows.append({"mutation": name, "file": file, "status": status,
                             "caught_by": what if status == "killed" else None,
                             "tests": tests, "wall_s": wall})
                print(f"{status:9s} {name}: {what} ({wall:.0f} s)", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                           capture_output=True)
    out = Path(args.out)
    if args.only and out.exists():  # keep the other mutations' rows
        ran = {r["mutation"] for r in rows}
        rows = [r for r in json.loads(out.read_text())["mutations"]
                if r["mutation"] not in ran] + rows
        order = list(MUTATIONS)
        rows.sort(key=lambda r: order.index(r["mutation"]) if r["mutation"] in order else 1e9)
    out.write_text(json.dumps({"machine": platform.platform(), "mutations": rows}, indent=1)
                   + "\n")
    print(args.out)


if __name__ == "__main__":
    main()
