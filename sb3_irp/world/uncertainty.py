"""Uncertainty propagation (paper Eq. up_1) and the Minkowski inflation of boxes.

Covariances follow ``Sigma_{k+1} = F Sigma_k F^T + Q`` (Kalman predict, no measurement update);
with the constant ``F`` and ``Q`` of :class:`~sb3_irp.world.layout.UncertaintyModel` the sequence
is state-independent and precomputed by :meth:`WorldSpec.covariances`.

The Minkowski sum of a box (axes ``u``, ``n``) and the confidence ellipse
``{x : x^T P^{-1} x <= k^2}`` (``P`` the ``(s, d)`` block of ``Sigma``) is contained in the box whose
half-extents grow by the ellipse's support ``k sqrt(u^T P u)`` along ``u`` and ``k sqrt(n^T P n)``
along ``n``; this is the tightest enclosing box with the vehicle's axes.

Participants at rest (``UncertaintyModel.static_speed > 0``) take the covariances without process noise
(:meth:`WorldSpec.static_covariances`): :func:`select_covariance` picks per participant.
"""

from __future__ import annotations

from sb3_irp.world._xp import Array, namespace, replace_fields
from sb3_irp.world.layout import (
    EGO_HEADING,
    EGO_LENGTH,
    EGO_WIDTH,
    OTH_HEADING,
    OTH_LENGTH,
    OTH_V_D,
    OTH_V_S,
    OTH_WIDTH,
)


def propagate_covariance(sigma0: Array, F: Array, Q: Array, steps: int) -> Array:
    """``[steps + 1, n, n]`` covariances ``Sigma_0 .. Sigma_steps`` (reference implementation)."""
    xp = namespace(sigma0, F, Q)
    out = [sigma0]
    for _ in range(steps):
        out.append(F @ out[-1] @ xp.matrix_transpose(F) + Q)
    return xp.stack(out, axis=0)


def at_rest(others: Array, static_speed: float) -> Array:
    """Boolean ``[...]``: participants ``[..., 7]`` perceived slower than ``static_speed`` m/s (never when
    ``static_speed <= 0``)."""
    xp = namespace(others)
    speed = xp.sqrt(others[..., OTH_V_S] ** 2 + others[..., OTH_V_D] ** 2)
    return speed < static_speed


def select_covariance(start: Array, moving: Array, static: Array, static_speed: float) -> Array:
    """Per participant, ``static`` where it is :func:`at_rest` at the prediction's start ``start [..., 7]``,
    else ``moving``: the leading dims of ``start`` broadcast against those of the covariances ``[..., n, n]``.
    ``static_speed <= 0`` (one model for all, the paper's) returns ``moving`` as it is."""
    if static_speed <= 0.0:
        return moving
    xp = namespace(moving, static)
    return xp.where(at_rest(start, static_speed)[..., None, None], static, moving)


def inflate_size(length: Array, width: Array, heading: Array, cov: Array, k_sigma: float) -> tuple[Array, Array]:
    """Length and width grown by ``2 k sqrt(u^T P u)`` along each box axis; ``cov [..., >=2, >=2]``."""
    xp = namespace(length, heading)
    cov = xp.asarray(cov, dtype=length.dtype, device=getattr(length, "device", None))
    c, s = xp.cos(heading), xp.sin(heading)
    pss, psd, pdd = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    var_u = c * c * pss + 2.0 * c * s * psd + s * s * pdd
    var_n = s * s * pss - 2.0 * c * s * psd + c * c * pdd
    return length + 2.0 * k_sigma * xp.sqrt(var_u), width + 2.0 * k_sigma * xp.sqrt(var_n)


def _inflated(x: Array, cov: Array, k_sigma: float, heading: int, length: int, width: int) -> Array:
    """``x`` with fields ``length`` and ``width`` (adjacent) grown by :func:`inflate_size`."""
    new_l, new_w = inflate_size(x[..., length], x[..., width], x[..., heading], cov, k_sigma)
    return replace_fields(x, {length: new_l, width: new_w})


def inflate_ego(ego: Array, cov: Array, k_sigma: float) -> Array:
    """Ego ``[..., 9]`` with Minkowski-inflated length and width; ``cov`` broadcasts to ``[..., >=2, >=2]``."""
    return _inflated(ego, cov, k_sigma, EGO_HEADING, EGO_LENGTH, EGO_WIDTH)


def inflate_others(others: Array, cov: Array, k_sigma: float) -> Array:
    """Others ``[..., K, 7]`` with Minkowski-inflated length and width; ``cov`` broadcasts to ``[..., K, >=2, >=2]``."""
    return _inflated(others, cov, k_sigma, OTH_HEADING, OTH_LENGTH, OTH_WIDTH)


def inflate_world(ego: Array, others: Array, ego_cov: Array, others_cov: Array, k_sigma: float) -> tuple[Array, Array]:
    """Ego ``[..., 9]`` and others ``[..., K, 7]`` with Minkowski-inflated length and width.

    ``ego_cov`` broadcasts to ``[..., 4, 4]`` and ``others_cov`` to ``[..., K, 4, 4]``.
    """
    return inflate_ego(ego, ego_cov, k_sigma), inflate_others(others, others_cov, k_sigma)
