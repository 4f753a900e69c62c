"""The allocation problem as the core sees it: validated means and covariances in a local frame.

Everything downstream (sigma points, policies, evaluation) takes a :class:`Problem`, so the checks
live here once: finite positions, matching dimensions, unique ids, symmetric positive
semi-definite covariances. Positions are in a local ENU frame in metres (2-D or 3-D), covariances
in m². This module does no I/O and reads no clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.errors import InputError

#: Relative tolerance for symmetry and positive semi-definiteness, against the largest
#: absolute eigenvalue (or 1 m², whichever is larger). Within it a covariance is symmetrised and
#: negative eigenvalues are clipped to 0; beyond it the covariance is refused.
PSD_RTOL = 1e-9

FloatArray = NDArray[np.float64]

_ScalarT = TypeVar("_ScalarT", bound=np.generic)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Vehicle:
    """A vehicle's position estimate: mean ``position_m`` (d,) and ``covariance_m2`` (d, d).

    ``speed_m_s`` is used only by the travel-time cost. ``turn_radius_m`` > 0 (a fixed-wing)
    makes its cost the shortest path it can turn along from its ``heading_rad`` (ENU, radians
    counter-clockwise from east; :mod:`gcs_alloc.alloc.turning`); 0, or no heading: a straight
    line.
    """

    id: str
    position_m: FloatArray
    covariance_m2: FloatArray
    speed_m_s: float | None = None
    heading_rad: float | None = None
    turn_radius_m: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Task:
    """A task location; ``covariance_m2`` is None when the location is known exactly."""

    id: str
    position_m: FloatArray
    covariance_m2: FloatArray | None = None


def psd_sqrt(cov: FloatArray) -> FloatArray:
    """Symmetric square root S (S @ S = cov) of a symmetric PSD matrix, singular ones included.

    A Cholesky factor fails as soon as one axis is known exactly; the eigen-decomposition does
    not, and its clipped eigenvalues keep the root real.
    """
    w, v = np.linalg.eigh(cov)
    w = np.clip(w, 0.0, None)
    out: FloatArray = (v * np.sqrt(w)) @ v.T
    return out


def _psd_sqrt_stack(covs: FloatArray) -> FloatArray:
    """:func:`psd_sqrt` of each matrix of a (k, d, d) stack, in one LAPACK batch (bit for bit
    the same as one call per matrix)."""
    w, v = np.linalg.eigh(covs)
    w = np.clip(w, 0.0, None)
    out: FloatArray = (v * np.sqrt(w)[..., None, :]) @ np.swapaxes(v, -1, -2)
    return out


def _check_covariances(raws: Sequence[ArrayLike], dim: int, whats: Sequence[str]) -> FloatArray:
    """:func:`_check_covariance` of many at once (a (k, d, d) stack, read-only), with the same
    numbers and the same error for the first bad one: the checks are vectorised, the few
    covariances that need clipping are repaired one by one."""
    covs = []
    for raw, what in zip(raws, whats, strict=True):
        try:
            cov = np.array(raw, dtype=np.float64)
        except (TypeError, ValueError):
            break  # _check_covariance below names it, after the ones before it are checked
        if cov.shape != (dim, dim):
            break
        covs.append(cov)
    k = len(covs)
    if k:
        c = np.stack(covs)
        ct = np.swapaxes(c, -1, -2)
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(c).all(axis=(1, 2))
            scale = np.maximum(1.0, np.abs(c).max(axis=(1, 2)))
            asym = np.abs(c - ct).max(axis=(1, 2))
            bad = ~finite | (asym > PSD_RTOL * scale)
        c = 0.5 * (c + ct)
        w = v = None
        if not bad.any():
            w, v = np.linalg.eigh(c)
            bad = w[:, 0] < -PSD_RTOL * np.maximum(1.0, np.abs(w).max(axis=1))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            _check_covariance(raws[i], dim, whats[i])  # raises with the exact message
            raise AssertionError("unreachable: the vectorised check disagrees")  # pragma: no cover
        assert w is not None and v is not None
        for neg in np.flatnonzero(w[:, 0] < 0.0):  # clipped one by one, as _check_covariance
            fixed = (v[neg] * np.clip(w[neg], 0.0, None)) @ v[neg].T
            c[neg] = 0.5 * (fixed + fixed.T)
    if k < len(raws):
        _check_covariance(raws[k], dim, whats[k])  # raises: not numeric, or the wrong shape
        raise AssertionError("unreachable: covariance accepted on its own")  # pragma: no cover
    out = c if k else np.zeros((0, dim, dim))
    out.setflags(write=False)
    return out


def _check_covariance(raw: ArrayLike, dim: int, what: str) -> FloatArray:
    try:
        cov = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: covariance_m2 is not a numeric matrix ({exc})") from None
    if cov.shape != (dim, dim):
        raise InputError(
            f"{what}: covariance_m2 has shape {cov.shape}, expected ({dim}, {dim}) to match "
            f"its {dim}-D position"
        )
    if not np.all(np.isfinite(cov)):
        raise InputError(f"{what}: covariance_m2 contains NaN or inf")
    scale = max(1.0, float(np.max(np.abs(cov))))
    asym = float(np.max(np.abs(cov - cov.T)))
    if asym > PSD_RTOL * scale:
        raise InputError(f"{what}: covariance_m2 is not symmetric (max |P - P^T| = {asym:.3g})")
    cov = 0.5 * (cov + cov.T)
    w, v = np.linalg.eigh(cov)
    if w[0] < -PSD_RTOL * max(1.0, float(np.max(np.abs(w)))):
        raise InputError(
            f"{what}: covariance_m2 is not positive semi-definite (smallest eigenvalue {w[0]:.3g})"
        )
    if w[0] < 0.0:
        cov = (v * np.clip(w, 0.0, None)) @ v.T
        cov = 0.5 * (cov + cov.T)
    cov.setflags(write=False)
    return cov


def _check_position(raw: ArrayLike, what: str) -> FloatArray:
    try:
        pos = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: position_m is not a list of numbers ({exc})") from None
    if pos.ndim != 1 or pos.shape[0] not in (2, 3):
        raise InputError(f"{what}: position_m must have 2 or 3 coordinates, got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise InputError(f"{what}: position_m contains NaN or inf")
    pos.setflags(write=False)
    return pos


def _unique_ids(ids: Sequence[str], kind: str) -> None:
    seen: set[str] = set()
    for ident in ids:
        if ident in seen:
            raise InputError(f"duplicate {kind} id {ident!r}")
        seen.add(ident)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Problem:
    """A validated allocation problem with ``m`` vehicles and ``n`` tasks in ``d`` dimensions.

    Build it with :meth:`Problem.build`. Arrays are read-only.

    Attributes
    ----------
    vehicle_ids, task_ids : tuple of str
    vehicle_mean_m : (m, d) array
    vehicle_cov_m2 : (m, d, d) array
    task_mean_m : (n, d) array
    task_cov_m2 : (n, d, d) array, zeros for tasks known exactly
    task_uncertain : (n,) bool array, True where the task has a non-zero covariance
    forbidden : (m, n) bool array, True for pairs that may never be assigned
    speed_m_s : (m,) array of cruise speeds (NaN where not given; only travel time needs them)
    heading_rad : (m,) array of ENU headings (NaN where not known)
    turn_radius_m : (m,) array of turning radii (0: turns on the spot, or no heading known)
    """

    vehicle_ids: tuple[str, ...]
    task_ids: tuple[str, ...]
    vehicle_mean_m: FloatArray
    vehicle_cov_m2: FloatArray
    task_mean_m: FloatArray
    task_cov_m2: FloatArray
    task_uncertain: NDArray[np.bool_]
    forbidden: NDArray[np.bool_]
    speed_m_s: FloatArray
    vehicle_sqrt_m: FloatArray = field(repr=False)
    heading_rad: FloatArray | None = None
    turn_radius_m: FloatArray | None = None
    task_sqrt_m: FloatArray = field(repr=False)
    joint_cov_m2: FloatArray | None = None
    joint_sqrt_m: FloatArray | None = field(default=None, repr=False)

    @property
    def correlated(self) -> bool:
        """True when the vehicles' errors are correlated (a joint covariance was given)."""
        return self.joint_cov_m2 is not None

    @property
    def m(self) -> int:
        return len(self.vehicle_ids)

    @property
    def n(self) -> int:
        return len(self.task_ids)

    @property
    def dim(self) -> int:
        return int(self.vehicle_mean_m.shape[1])

    @classmethod
    def build(
        cls,
        vehicles: Sequence[Vehicle],
        tasks: Sequence[Task],
        forbidden: Iterable[tuple[str, str]] = (),
        joint_covariance_m2: ArrayLike | None = None,
    ) -> Problem:
        """Validate vehicles and tasks and stack them into arrays.

        Raises
        ------
        InputError
            Naming the vehicle or task and the field: empty fleet or task list, duplicate ids,
            NaN/inf positions, mismatched dimensions, a covariance that is not symmetric or not
            positive semi-definite (beyond :data:`PSD_RTOL`), an unknown id in ``forbidden``, a
            ``joint_covariance_m2`` whose diagonal blocks are not the vehicles' covariances.

        Notes
        -----
        ``joint_covariance_m2`` (d·m × d·m, vehicles in order, their coordinates together) gives
        correlated vehicle errors, e.g. from a shared GNSS error. Its diagonal blocks must equal
        the vehicles' own ``covariance_m2``. The paper's framework and Monte Carlo then use the
        joint distribution (the naive path: the fast path needs independent vehicles); E[c_ij]
        depends only on the marginals, so ``expected`` is unchanged.
        """
        if not vehicles:
            raise InputError("vehicles: the fleet is empty")
        if not tasks:
            raise InputError("tasks: the task list is empty")
        _unique_ids([v.id for v in vehicles], "vehicle")
        _unique_ids([t.id for t in tasks], "task")

        v_pos = [_check_position(v.position_m, f"vehicle {v.id!r}") for v in vehicles]
        dim = v_pos[0].shape[0]
        for v, p in zip(vehicles, v_pos):
            if p.shape[0] != dim:
                raise InputError(
                    f"vehicle {v.id!r}: position_m is {p.shape[0]}-D but vehicle "
                    f"{vehicles[0].id!r} is {dim}-D"
                )
        t_pos = [_check_position(t.position_m, f"task {t.id!r}") for t in tasks]
        for t, p in zip(tasks, t_pos):
            if p.shape[0] != dim:
                raise InputError(f"task {t.id!r}: position_m is {p.shape[0]}-D, vehicles are {dim}-D")

        vc = np.array(_check_covariances([v.covariance_m2 for v in vehicles], dim,
                                         [f"vehicle {v.id!r}" for v in vehicles]))
        uncertain = [j for j, t in enumerate(tasks) if t.covariance_m2 is not None]
        tc = np.zeros((len(tasks), dim, dim))
        if uncertain:
            tc[uncertain] = _check_covariances(
                [t.covariance_m2 for t in tasks if t.covariance_m2 is not None], dim,
                [f"task {tasks[j].id!r}" for j in uncertain])
        speeds = []
        for v in vehicles:
            if v.speed_m_s is None:
                speeds.append(np.nan)
            elif not (np.isfinite(v.speed_m_s) and v.speed_m_s > 0):
                raise InputError(f"vehicle {v.id!r}: speed_m_s must be a positive number")
            else:
                speeds.append(float(v.speed_m_s))
        headings, radii = [], []
        for v in vehicles:
            radius = v.turn_radius_m
            if isinstance(radius, bool) or not isinstance(radius, int | float) \
                    or not (np.isfinite(radius) and radius >= 0):
                raise InputError(f"vehicle {v.id!r}: turn_radius_m must be a number >= 0, "
                                 f"got {radius!r}")
            if v.heading_rad is not None and not np.isfinite(v.heading_rad):
                raise InputError(f"vehicle {v.id!r}: heading_rad must be finite (or None), "
                                 f"got {v.heading_rad!r}")
            if v.heading_rad is None:  # no heading: no turn to model
                headings.append(np.nan)
                radii.append(0.0)
            else:
                headings.append(float(v.heading_rad))
                radii.append(float(radius))

        v_index = {v.id: i for i, v in enumerate(vehicles)}
        t_index = {t.id: j for j, t in enumerate(tasks)}
        mask = np.zeros((len(vehicles), len(tasks)), dtype=bool)
        for pair in forbidden:
            vid, tid = pair
            if vid not in v_index:
                raise InputError(f"forbidden: unknown vehicle id {vid!r}")
            if tid not in t_index:
                raise InputError(f"forbidden: unknown task id {tid!r}")
            mask[v_index[vid], t_index[tid]] = True

        def frozen(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
            a.setflags(write=False)
            return a

        joint = joint_sqrt = None
        if joint_covariance_m2 is not None:
            size = dim * len(vehicles)
            joint = _check_covariance(joint_covariance_m2, size, "joint_covariance_m2")
            for i, v in enumerate(vehicles):
                blk = joint[i * dim:(i + 1) * dim, i * dim:(i + 1) * dim]
                if not np.allclose(blk, vc[i], rtol=1e-9, atol=1e-12):
                    raise InputError(f"joint_covariance_m2: diagonal block of vehicle {v.id!r} "
                                     f"differs from its covariance_m2")
            joint_sqrt = psd_sqrt(joint)
            joint_sqrt.setflags(write=False)
        return cls(
            vehicle_ids=tuple(v.id for v in vehicles),
            task_ids=tuple(t.id for t in tasks),
            vehicle_mean_m=frozen(np.stack(v_pos)),
            vehicle_cov_m2=frozen(vc),
            task_mean_m=frozen(np.stack(t_pos)),
            task_cov_m2=frozen(tc),
            task_uncertain=frozen(np.any(tc != 0.0, axis=(1, 2))),
            forbidden=frozen(mask),
            speed_m_s=frozen(np.array(speeds)),
            vehicle_sqrt_m=frozen(_psd_sqrt_stack(vc)),
            heading_rad=frozen(np.array(headings)) if any(radii) else None,
            turn_radius_m=frozen(np.array(radii)) if any(radii) else None,
            task_sqrt_m=frozen(_psd_sqrt_stack(tc)),
            joint_cov_m2=joint,
            joint_sqrt_m=joint_sqrt,
        )
