import numpy as np


def central_difference(f, x, h):
    """(f(x + h) - f(x - h)) / (2h); truncation error O(h^2 f''')."""
    return (f(x + h) - f(x - h)) / (2 * h)


def deviatoric(S):
    S = np.asarray(S)
    return S - np.trace(S, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3
