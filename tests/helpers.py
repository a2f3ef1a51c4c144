import numpy as np


def central_difference(f, x, h):
    """(f(x + h) - f(x - h)) / (2h); truncation error O(h^2 f''')."""
    return (f(x + h) - f(x - h)) / (2 * h)


def deviatoric(S):
    S = np.asarray(S)
    return S - np.trace(S, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3


def linear_growth_rate(k: float, Oh: float) -> float:
    """Growth rate omega of a mode exp(omega t + i k z) of a viscous cylinder in vacuum
    (Rayleigh, Chandrasekhar; design brief, section 3): the positive real root of det M = 0,
    bracketed by 0 and the inviscid rate."""
    import math

    from scipy.optimize import brentq
    from scipy.special import iv, ivp

    x = k

    def det(w):
        l = math.sqrt(x**2 + w / Oh)
        M = np.array([[x * iv(1, x), iv(1, l), -w],
                      [2 * x**2 * iv(1, x), (x**2 + l**2) / x * iv(1, l), 0.0],
                      [w * iv(0, x) + 2 * Oh * x**2 * ivp(1, x), 2 * Oh * l * ivp(1, l),
                       -(1 - x**2)]])
        return np.linalg.det(M)

    w_inv = math.sqrt(x * iv(1, x) * (1 - x**2) / iv(0, x))
    return brentq(det, 1e-8, w_inv)
