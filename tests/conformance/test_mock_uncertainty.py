"""The mock's reported uncertainty over time follows the firmware's: sigma(t) at boot, through a
GPS outage and after an estimator reset, against transcripts of the real SITL binaries.

Each transcript's GCS side is replayed to a mock vehicle configured as that SITL was
(:func:`test_mock_vs_firmware.firmware_config`: the firmware's boot and estimator, its converged
sigma, the faults the GCS caused). From both sides' messages the same things are read, by meaning:

* sigma(t), per horizontal axis and up: PX4 from ESTIMATOR_STATUS (pos_horiz_accuracy / sqrt 2,
  pos_vert_accuracy) and ODOMETRY (the pose covariance's diagonal); ArduPilot reports only the
  receiver's GPS_RAW_INT h_acc / v_acc;
* the phases' starts: the estimator (re)started (first message; ``ekf2 start``), GPS fused (the
  position given again after a gap: GLOBAL_POSITION_INT on PX4, EKF_STATUS_REPORT / ESTIMATOR_STATUS
  flags with the absolute horizontal position), the GPS switched off and on (the GCS's PARAM_SET),
  the estimator giving up the horizontal position (the flags) and GLOBAL_POSITION_INT stopping.

Then, for every firmware sample: the mock's sigma at the same time since the start of the same
phase is within :data:`SIGMA_TOL` (skipping the first :data:`SETTLE_S` of a phase, where a sigma
moves by orders of magnitude within one message period); each phase starts on the mock within
:data:`PHASE_TOL_S` of the firmware (the boot milestones' tolerance for boot and reset fusions);
sigma grows while the estimator is unaided and drops at fusion on both sides; the last sample
agrees within :data:`FINAL_TOL`. ArduPilot: the receiver's figures, the fix and satellites in the
outage, the EKF flags' phases, and the estimate's drift against the mock's sigma.

``python tests/conformance/test_mock_uncertainty.py`` prints the firmware's and the mock's sigma
side by side for every transcript.
"""

from __future__ import annotations

import bisect
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

if __package__ in (None, ""):  # run as a script: import the sibling module as the tests do
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    __package__ = "tests.conformance"

from sitl_mock.constants import Flavour
from sitl_mock.uncertainty import SITL_SIGMA_ENU_M, EstimatorProfile

from .test_mock_vs_firmware import DIR, Entry, _entries, _load, _num, faults_of, replay

#: sigma within this factor of the firmware's (the fits' worst error is 24 %; two PX4 boots
#: differed by 13 % at the same time since start).
SIGMA_TOL = 1.35
#: Samples this soon after a phase starts are not compared (sigma changes ~100x in one message);
#: after the estimator (re)starts, longer: its first seconds differ by up to 50 % between boots.
SETTLE_S = 1.5
SETTLE_UNAIDED_S = 5.0
#: A phase starts on the mock within this of the firmware (ESTIMATOR_STATUS comes at 1 Hz and the
#: recorded telemetry is a sample: every 1-3 s in these transcripts).
PHASE_TOL_S = 2.0
#: Boot and reset fusions: the boot milestones' tolerance, max(5 s, 25 % of the time since start).
_FUSION_TOL_S, _FUSION_TOL_REL = 5.0, 0.25
FINAL_TOL = 1.10

_POS_HORIZ_ABS = 16  # ESTIMATOR_STATUS / EKF_STATUS_REPORT flag, both dialects
_GAP_S = 8.0  # no GLOBAL_POSITION_INT for this long: the estimator gives no position

TRANSCRIPTS = {name: DIR / f"{name}.json" for name in (
    "px4-boot", "px4-gps-outage", "px4-estimator-reset", "ardupilot-boot", "ardupilot-gps-outage")}


@dataclass(frozen=True, slots=True)
class Sample:
    t_s: float
    sigma_h_m: float  # per horizontal axis
    sigma_v_m: float


def px4_sigmas(entries: list[Entry]) -> list[Sample]:
    out = []
    for e in entries:
        f = e.fields
        if e.source != "vehicle":
            continue
        if e.kind == "ESTIMATOR_STATUS":
            out.append(Sample(e.t_s, _num(f["pos_horiz_accuracy"]) / math.sqrt(2),
                              _num(f["pos_vert_accuracy"])))
        elif e.kind == "ODOMETRY":
            pc = [_num(x) for x in f["pose_covariance"]]
            out.append(Sample(e.t_s, math.sqrt((pc[0] + pc[6]) / 2), math.sqrt(pc[11])))
    return sorted(out, key=lambda s: s.t_s)


def _vehicle(entries: list[Entry], kind: str) -> list[Entry]:
    return [e for e in entries if e.source == "vehicle" and e.kind == kind]


def position_phases(entries: list[Entry]) -> tuple[list[float], list[float]]:
    """(starts, stops) of GLOBAL_POSITION_INT with lat/lon: a start is the first after a gap of
    _GAP_S (or the very first), a stop the last before one."""
    times = [e.t_s for e in _vehicle(entries, "GLOBAL_POSITION_INT")
             if (e.fields["lat"], e.fields["lon"]) != (0, 0)]
    starts, stops = times[:1], []
    for a, b in itertools.pairwise(times):
        if b - a > _GAP_S:
            stops.append(a)
            starts.append(b)
    return starts, stops


def flag_changes(entries: list[Entry], kind: str) -> list[tuple[float, bool]]:
    """Times the absolute horizontal position flag changes in ``kind``'s flags (first included)."""
    out: list[tuple[float, bool]] = []
    for e in _vehicle(entries, kind):
        on = bool(int(e.fields["flags"]) & _POS_HORIZ_ABS)
        if not out or out[-1][1] != on:
            out.append((e.t_s, on))
    return out


def gcs_switches(doc: dict[str, Any]) -> tuple[list[float], list[float]]:
    """(GPS off, GPS on) times of the GCS's PARAM_SETs, resets (``ekf2 start``)."""
    faults = faults_of(doc)
    edges = sorted([w.start_s for w in faults.gps_outages]
                   + [w.end_s for w in faults.gps_outages if w.end_s is not None])
    return edges, list(faults.estimator_reset_at_s)


@dataclass(frozen=True, slots=True)
class Side:
    """What one side (firmware or mock) did: its sigmas and its phases' starts, by name."""

    samples: list[Sample]
    phases: list[tuple[float, str]]


def px4_side(entries: list[Entry], doc: dict[str, Any]) -> Side:
    samples = px4_sigmas(entries)
    edges, resets = gcs_switches(doc)
    starts, stops = position_phases(entries)
    flags = flag_changes(entries, "ESTIMATOR_STATUS")
    phases = [(samples[0].t_s, "estimator started")]
    phases += [(t, "estimator reset") for t in resets]
    phases += [(t, "GPS fused") for t in starts]
    phases += [(t, "GPS off" if i % 2 == 0 else "GPS on") for i, t in enumerate(edges)]
    phases += [(t, "position lost") for t in stops
               if any(a <= t for a in edges[::2]) and not any(t - 3.0 < r <= t for r in resets)]
    phases += [(t, "aiding lost") for t, on in flags[1:]
               if not on and not any(abs(t - r) < 3.0 for r in resets)]
    return Side(samples, sorted(phases))


def _phase_at(side: Side, t: float) -> tuple[int, float, str] | None:
    times = [p[0] for p in side.phases]
    i = bisect.bisect_right(times, t) - 1
    return None if i < 0 else (i, side.phases[i][0], side.phases[i][1])


def _sigma_at(samples: list[Sample], t: float) -> Sample:
    """The side's sigma at ``t`` (the nearest sample no later than it, else the first)."""
    times = [s.t_s for s in samples]
    i = max(0, bisect.bisect_right(times, t) - 1)
    return samples[i]


def _mock_entries(doc: dict[str, Any]) -> list[Entry]:
    return replay(doc).entries


def _fusion_tol(t_since_start: float) -> float:
    return max(_FUSION_TOL_S, _FUSION_TOL_REL * t_since_start)


def compare_px4(doc: dict[str, Any]) -> list[str]:
    fw_entries = _entries(doc)
    fw, mock = px4_side(fw_entries, doc), px4_side(_mock_entries(doc), doc)
    diffs = []
    names_fw = [p[1] for p in fw.phases]
    names_mock = [p[1] for p in mock.phases]
    if names_fw != names_mock:
        return [f"phases: firmware {fw.phases}, mock {mock.phases}"]
    for (tf, name), (tm, _) in zip(fw.phases, mock.phases, strict=True):
        tol = PHASE_TOL_S
        if name == "GPS fused" and (prev := _phase_at(fw, tf - 1e-6)) and prev[2] in (
                "estimator started", "estimator reset"):
            tol = _fusion_tol(tf - prev[1])
        if abs(tf - tm) > tol:
            diffs.append(f"{name}: at {tf:.1f} s on the firmware, {tm:.1f} s on the mock "
                         f"(tolerance {tol:.1f} s)")
    worst: dict[str, tuple[float, str]] = {}
    for s in fw.samples:
        here = _phase_at(fw, s.t_s)
        if here is None:
            continue
        i, start, name = here
        tau = s.t_s - start
        end_fw = fw.phases[i + 1][0] if i + 1 < len(fw.phases) else math.inf
        end_mock = mock.phases[i + 1][0] if i + 1 < len(mock.phases) else math.inf
        t_mock = mock.phases[i][0] + tau
        settle = SETTLE_UNAIDED_S if name in ("estimator started", "estimator reset") else SETTLE_S
        if tau < settle or t_mock >= end_mock or s.t_s >= end_fw:
            continue
        m = _sigma_at(mock.samples, t_mock)
        for axis, a, b in (("horizontal", s.sigma_h_m, m.sigma_h_m),
                           ("vertical", s.sigma_v_m, m.sigma_v_m)):
            ratio = b / a
            if not 1 / SIGMA_TOL <= ratio <= SIGMA_TOL:
                key = f"{axis} sigma in '{name}'"
                if key not in worst or abs(math.log(ratio)) > abs(math.log(worst[key][0])):
                    worst[key] = (ratio, (f"{key}, {tau:.1f} s in: firmware {a:.3f} m, mock "
                                          f"{b:.3f} m (x{ratio:.2f})"))
    diffs += [text for _, text in worst.values()]
    last = fw.samples[-1]
    m = _sigma_at(mock.samples, last.t_s)
    for axis, a, b in (("horizontal", last.sigma_h_m, m.sigma_h_m),
                       ("vertical", last.sigma_v_m, m.sigma_v_m)):
        if not 1 / FINAL_TOL <= b / a <= FINAL_TOL:
            diffs.append(f"final {axis} sigma at {last.t_s:.1f} s: firmware {a:.3f} m, "
                         f"mock {b:.3f} m")
    return diffs


# ----------------------------------------------------------------------------- the tests

def _doc(name: str) -> dict[str, Any]:
    path = TRANSCRIPTS[name]
    if not path.exists():
        pytest.skip(f"no transcript {path.name}")
    return _load(path)


@pytest.mark.parametrize("name", ["px4-boot", "px4-gps-outage", "px4-estimator-reset"])
def test_px4_reports_sigma_over_time_as_the_firmware_did(name: str) -> None:
    doc = _doc(name)
    diffs = compare_px4(doc)
    assert not diffs, f"{name} ({doc['firmware']}):\n  " + "\n  ".join(diffs)


@pytest.mark.parametrize("name", ["px4-boot", "px4-gps-outage", "px4-estimator-reset"])
def test_px4_sigma_grows_unaided_and_drops_when_gps_is_fused(name: str) -> None:
    """The shape, on both sides: from the (re)start the horizontal sigma grows more than
    100-fold, and the first sample after fusion (within 1.5 s) is below 1 % of the last
    unaided one."""
    doc = _doc(name)
    for label, entries in (("firmware", _entries(doc)), ("mock", _mock_entries(doc))):
        side = px4_side(entries, doc)
        starts = [t for t, n in side.phases if n in ("estimator started", "estimator reset")]
        fusions = [t for t, n in side.phases if n == "GPS fused"]
        for start in starts:
            fusion = min(t for t in fusions if t > start)
            unaided = [s for s in side.samples if start <= s.t_s < fusion]
            after = [s for s in side.samples if fusion <= s.t_s < fusion + 1.5]
            assert unaided[-1].sigma_h_m > 100 * min(s.sigma_h_m for s in unaided[:3]), \
                (label, start, unaided[:3], unaided[-1])
            assert after and after[0].sigma_h_m < 0.01 * unaided[-1].sigma_h_m, \
                (label, fusion, unaided[-1], after)


def test_px4_outage_sigma_grows_then_converges_back() -> None:
    doc = _doc("px4-gps-outage")
    (off, on), _ = gcs_switches(doc)
    for label, entries in (("firmware", _entries(doc)), ("mock", _mock_entries(doc))):
        samples = px4_sigmas(entries)
        before = _sigma_at(samples, off - 0.01)
        at_end = _sigma_at(samples, on - 0.01)
        settled = _sigma_at(samples, on + 15.0)
        assert at_end.sigma_h_m > 50 * before.sigma_h_m, (label, before, at_end)
        assert settled.sigma_h_m < 1.1 * before.sigma_h_m, (label, before, settled)
        gps = [e for e in _vehicle(entries, "GPS_RAW_INT") if off + 0.2 < e.t_s < on]
        assert gps and all(e.fields["fix_type"] < 2 and e.fields["satellites_visible"] == 0
                           and e.fields["h_acc"] == 100_000 for e in gps), (label, gps[:1])


def _ap_receiver(e: Entry) -> tuple[bool, int | None, int, int]:
    f = e.fields
    fixed = f["fix_type"] >= 3
    return fixed, None if fixed else f["satellites_visible"], f["h_acc"], f["v_acc"]


@pytest.mark.parametrize("name", ["ardupilot-boot", "ardupilot-gps-outage"])
def test_ardupilot_reports_the_receivers_accuracy_as_the_firmware_did(name: str) -> None:
    """ArduPilot sends no covariance: GPS_RAW_INT h_acc/v_acc are the receiver's, unchanged from
    the first fix through an outage (fix_type 1, 3 satellites), on both sides."""
    doc = _doc(name)
    fw = [e for e in _vehicle(_entries(doc), "GPS_RAW_INT") if e.fields["fix_type"] != 0]
    mock = _vehicle(_mock_entries(doc), "GPS_RAW_INT")
    for e in fw:
        near = [m for m in mock if abs(m.t_s - e.t_s) <= PHASE_TOL_S]
        assert any(_ap_receiver(m) == _ap_receiver(e) for m in near), \
            (e.t_s, _ap_receiver(e), [_ap_receiver(m) for m in near])


def test_ardupilot_ekf_phases_and_drift_follow_the_firmware() -> None:
    doc = _doc("ardupilot-gps-outage")
    (off, on), _ = gcs_switches(doc)
    fw_entries, mock_entries = _entries(doc), _mock_entries(doc)

    def flags(entries: list[Entry]) -> list[tuple[float, int]]:
        out: list[tuple[float, int]] = []
        for e in _vehicle(entries, "EKF_STATUS_REPORT"):
            if not out or out[-1][1] != e.fields["flags"]:
                out.append((e.t_s, e.fields["flags"]))
        return out
    a, b = flags(fw_entries), flags(mock_entries)
    assert [f for _, f in a] == [f for _, f in b], (a, b)
    for (ta, fa), (tb, _) in zip(a, b, strict=True):
        tol = _fusion_tol(ta) if ta < off else PHASE_TOL_S
        assert abs(ta - tb) <= tol, (fa, ta, tb)

    def drift_m(entries: list[Entry]) -> list[tuple[float, float]]:
        """Per-axis RMS offset of GLOBAL_POSITION_INT from where it was before the outage."""
        gpi = [e for e in _vehicle(entries, "GLOBAL_POSITION_INT") if e.fields["lat"] != 0]
        ref = [e for e in gpi if off - 15.0 < e.t_s < off]
        lat0 = sum(e.fields["lat"] for e in ref) / len(ref)
        lon0 = sum(e.fields["lon"] for e in ref) / len(ref)
        k = math.cos(math.radians(doc["home"][0]))
        return [(e.t_s, math.hypot((e.fields["lat"] - lat0) * 0.0111319,
                                   (e.fields["lon"] - lon0) * 0.0111319 * k) / math.sqrt(2))
                for e in gpi if off < e.t_s < on + 5.0]
    fw_drift, mock_drift = drift_m(fw_entries), drift_m(mock_entries)
    # The firmware's one recorded drift, where it was held, is within 3 sigma of the mock's
    # model and more than a quarter of it (the model is not over-conservative); both are held
    # still, and back on the GPS within 3 s of its return (within 4 sigma of the receiver:
    # SITL's GPS has no noise, the mock's has).
    ap = EstimatorProfile.firmware_like(Flavour.ARDUPILOT)
    assert ap.dead_reckoning_h is not None and ap.hold_after_s is not None
    sigma_hold = ap.dead_reckoning_h.at(0.0, ap.hold_after_s)
    held_fw = [d for t, d in fw_drift if off + ap.hold_after_s + 2 < t < on]
    assert held_fw and max(held_fw) - min(held_fw) < 0.05, held_fw
    assert 0.25 < held_fw[-1] / sigma_hold < 3.0, (held_fw[-1], sigma_hold)
    held_mock = [d for t, d in mock_drift if off + ap.hold_after_s + 2 < t < on]
    assert held_mock and max(held_mock) - min(held_mock) < 0.05, held_mock
    receiver_m = SITL_SIGMA_ENU_M[Flavour.ARDUPILOT][0]
    for label, drift in (("firmware", fw_drift), ("mock", mock_drift)):
        back = [d for t, d in drift if on + 3.0 < t]
        assert back and max(back) < 4 * receiver_m < min(held_fw), (label, back)


# ----------------------------------------------------------------------------- figures

def figures() -> None:
    """Print firmware vs mock sigma (per axis; m) at the firmware's samples, per transcript."""
    for name in ("px4-boot", "px4-gps-outage", "px4-estimator-reset"):
        doc = _doc(name)
        fw, mock = px4_side(_entries(doc), doc), px4_side(_mock_entries(doc), doc)
        print(f"\n{name} ({doc['firmware']})")
        print("phases, firmware | mock: " + "; ".join(
            f"{n} {a:.1f} | {b:.1f}" for (a, n), (b, _) in zip(fw.phases, mock.phases,
                                                                strict=False)))
        print(f"{'t s':>7} {'phase':>18} {'tau s':>6} | {'fw sh':>8} {'mock sh':>8} | "
              f"{'fw sv':>7} {'mock sv':>7}")
        shown = -math.inf
        for s in fw.samples:
            here = _phase_at(fw, s.t_s)
            if here is None or s.t_s - shown < 2.5:
                continue
            shown = s.t_s
            i, start, phase = here
            t_mock = mock.phases[i][0] + (s.t_s - start) if i < len(mock.phases) else s.t_s
            m = _sigma_at(mock.samples, t_mock)
            print(f"{s.t_s:7.1f} {phase:>18} {s.t_s - start:6.1f} | {s.sigma_h_m:8.3f} "
                  f"{m.sigma_h_m:8.3f} | {s.sigma_v_m:7.3f} {m.sigma_v_m:7.3f}")


if __name__ == "__main__":
    figures()
