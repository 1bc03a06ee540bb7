"""Replay measured RSSI logs through the ranging estimators (pure; no file I/O).

Data: the FEUP January 2019 campaign (A. Rodrigues et al., University of
Porto, CC BY 4.0; see ``rfbump/data/feup-2019/README.md``): fixed Wi-Fi access
points, clients riding laps past them, one row per second with the GPS
distance and the mean RSSI of that second.

Method
------
1. :func:`parse_rssi_log` reads the CSV text; :func:`extract_passes` keeps one
   sender:receiver pair, the rows in laps with a received frame, and cuts them
   into *passes*: runs without gaps longer than ``max_gap_s``, split where the
   client turns round (the sign of its velocity along the principal axis of
   its positions flips). The odometer is the integral of the logged speed.
2. Passes alternate between two folds. Calibration (:func:`calibrate_passes`:
   intercept, exponent, scatter, its correlated share, the RSU's lateral
   offset, where the RSSI peak lies, and the clock offset between the RSSI
   and GPS logs) is fitted on one fold and the estimators are evaluated on
   the other, then the folds swap. No sample is ever used for both.
3. Ranging error: :math:`|\\hat d - d|` against the GPS distance, by band of
   true distance (``0-20``, ``20-40``, ``40-60``, ``60-100``, ``100-200`` m):
   count, median, 90th percentile. A sample where an estimator gives no
   distance (``threshold`` below the reference level) is not counted; the
   count says how many it gave.
4. Direction accuracy at lag :math:`L`: for each sample :math:`t` with
   :math:`|d(t-L) - d(t)| \\ge` ``min_radial_m``, the truth is whether the
   client got nearer over the last :math:`L` seconds; the estimate is the
   estimator's call at :math:`t` from samples up to :math:`t`. The FIR-trend
   estimators (``threshold``, ``inversion``, as in the paper) call
   :math:`\\mathrm{sign}(\\bar r_t - \\bar r_{t-L})`; ``fit`` gives its
   likelihood-ratio call. "Undecided" counts as wrong.

The estimators themselves live in :mod:`rfbump.ivu.filters` (eq. (6) and its
trend) and :mod:`rfbump.ivu.ranging` (the paper's -48 dBm threshold, the
inversion, the ``fit`` bank); this module only cuts, calibrates and scores.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import DataError, ParameterError
from rfbump.ivu.filters import moving_average, trend_direction
from rfbump.ivu.ranging import (
    ESTIMATOR_NAMES,
    FitParams,
    PathLossModel,
    RangeBank,
    calibrate,
    inversion_distance_m,
    threshold_distance_m,
)

FloatArray = npt.NDArray[np.float64]

BANDS_M: tuple[tuple[float, float], ...] = (
    (0.0, 20.0),
    (20.0, 40.0),
    (40.0, 60.0),
    (60.0, 100.0),
    (100.0, 200.0),
)
#: The ``threshold`` estimator's level [dBm]: the paper's.
REFERENCE_RSSI_DBM_DEFAULT = paper.REFERENCE_RSSI_DBM
#: Order of the moving average over the client's position that finds its
#: turnarounds (not the paper's RSSI filter; the same three taps).
_TURN_SMOOTHING_ORDER = 2
_REQUIRED = (
    "senderId",
    "receiverId",
    "systime",
    "receiverDist",
    "receiverX",
    "receiverY",
    "receiverSpeed",
    "isInLap",
    "rssiMean",
)


@dataclass(frozen=True)
class RssiLog:
    """The columns of an RSSI log (one entry per row, shapes ``(k,)``)."""

    sender: npt.NDArray[np.str_]
    receiver: npt.NDArray[np.str_]
    time_s: FloatArray
    dist_m: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    speed_mps: FloatArray
    in_lap: npt.NDArray[np.bool_]
    rssi_dbm: FloatArray

    def pairs(self) -> list[str]:
        """The ``sender:receiver`` pairs the log holds, sorted."""
        return sorted({f"{s}:{r}" for s, r in zip(self.sender, self.receiver, strict=True)})


def _num(value: str) -> float:
    try:
        return float(value) if value.strip() else math.nan
    except ValueError:
        return math.nan


def parse_rssi_log(text: str, *, source: str = "<text>") -> RssiLog:
    """Parse the CSV text of an RSSI log (the FEUP ``rssi-log.csv`` layout).

    Raises
    ------
    DataError
        If a required column is missing or no row parses.
    """
    reader = csv.DictReader(io.StringIO(text))
    fields = reader.fieldnames or []
    missing = [c for c in _REQUIRED if c not in fields]
    if missing:
        raise DataError(f"{source}: missing column(s) {', '.join(missing)}")
    cols: dict[str, list[str]] = {c: [] for c in _REQUIRED}
    for row in reader:
        for c in _REQUIRED:
            cols[c].append(row.get(c) or "")
    if not cols["systime"]:
        raise DataError(f"{source}: no data rows")

    def f(name: str) -> FloatArray:
        return np.array([_num(v) for v in cols[name]], dtype=np.float64)

    return RssiLog(
        sender=np.array(cols["senderId"]),
        receiver=np.array(cols["receiverId"]),
        time_s=f("systime"),
        dist_m=f("receiverDist"),
        x_m=f("receiverX"),
        y_m=f("receiverY"),
        speed_mps=f("receiverSpeed"),
        in_lap=f("isInLap") == 1.0,
        rssi_dbm=f("rssiMean"),
    )


@dataclass(frozen=True)
class Pass:
    """One pass of the client past the access point (shapes ``(k,)``).

    ``rssi_time_s`` is the RSSI log's clock; the position columns may be
    re-aligned to it by :meth:`aligned`.
    """

    time_s: FloatArray
    rssi_dbm: FloatArray
    dist_m: FloatArray
    odometer_m: FloatArray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def aligned(self, offset_s: float, raw: _Track) -> Pass:
        """The pass with distance and odometer taken ``offset_s`` later on the GPS clock."""
        t = self.time_s + offset_s
        return replace(
            self,
            dist_m=np.interp(t, raw.time_s, raw.dist_m),
            odometer_m=np.interp(t, raw.time_s, raw.odometer_m),
        )


@dataclass(frozen=True)
class _Track:
    time_s: FloatArray
    dist_m: FloatArray
    odometer_m: FloatArray


def extract_passes(
    log: RssiLog,
    pair: str,
    *,
    max_gap_s: float = 3.0,
    min_len: int = 8,
) -> tuple[list[Pass], list[_Track]]:
    """Cut one pair's lap rows into passes (see the module docstring).

    Returns
    -------
    (passes, tracks)
        The passes, and for each the continuous run it came from (used to
        re-align the clocks).

    Raises
    ------
    DataError
        If the pair is not in the log or yields no pass.
    """
    if ":" not in pair:
        raise ParameterError("pair", pair, "sender:receiver, e.g. ap1:w2")
    snd, rcv = pair.split(":", 1)
    sel = (log.sender == snd) & (log.receiver == rcv)
    if not sel.any():
        raise DataError(f"pair {pair!r} is not in the log (it holds {', '.join(log.pairs())})")
    ok = (
        sel
        & log.in_lap
        & np.isfinite(log.rssi_dbm)
        & (log.rssi_dbm > -100.0)
        & np.isfinite(log.dist_m)
        & np.isfinite(log.x_m)
        & np.isfinite(log.y_m)
        & np.isfinite(log.speed_mps)
    )
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(log.time_s[idx], kind="stable")]
    if idx.size < min_len:
        raise DataError(f"pair {pair!r}: only {idx.size} usable rows (in laps, with RSSI)")
    t = log.time_s[idx]
    xy = np.column_stack([log.x_m[idx], log.y_m[idx]])
    centred = xy - xy.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    u = centred @ vt[0]
    passes: list[Pass] = []
    tracks: list[_Track] = []
    run_breaks = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    for run in np.split(np.arange(idx.size), run_breaks):
        if run.size < min_len:
            continue
        rt = t[run]
        speed = np.maximum(log.speed_mps[idx][run], 0.0)
        odo = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(rt))])
        track = _Track(rt, log.dist_m[idx][run], odo)
        # Turnarounds: the velocity along the principal axis changes sign.
        smooth_u = moving_average(u[run], _TURN_SMOOTHING_ORDER)
        vel = np.gradient(smooth_u, rt) if run.size > 2 else np.zeros(run.size)
        sign = np.sign(vel)
        sign[sign == 0] = 1
        cuts = np.flatnonzero(np.diff(sign) != 0) + 1
        for seg in np.split(np.arange(run.size), cuts):
            if seg.size < min_len:
                continue
            passes.append(
                Pass(
                    time_s=rt[seg],
                    rssi_dbm=log.rssi_dbm[idx][run][seg],
                    dist_m=track.dist_m[seg],
                    odometer_m=odo[seg],
                )
            )
            tracks.append(track)
    if not passes:
        raise DataError(f"pair {pair!r}: no pass of at least {min_len} samples")
    return passes, tracks


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate_passes` fits on the training passes."""

    model: PathLossModel
    fit: FitParams
    clock_offset_s: float


def _concat(passes: list[Pass], attr: str) -> FloatArray:
    return np.concatenate([getattr(p, attr) for p in passes])


def _smoothed_peak_position(p: Pass, fit: FitParams) -> float:
    """Where the ``fit`` estimator's peak detector puts the RSSI peak [m, odometer]."""
    y = p.rssi_dbm[0]
    lag = 0.0
    best, at = -math.inf, float(p.odometer_m[0])
    for k in range(1, len(p)):
        step = abs(p.odometer_m[k] - p.odometer_m[k - 1])
        a = min(1.0 - math.exp(-step / fit.peak_smoothing_m), fit.peak_alpha_max)
        y = y + a * (p.rssi_dbm[k] - y)
        lag = (1.0 - a) * (lag + step)
        if y > best:
            best, at = y, float(p.odometer_m[k]) - lag
    return at


def calibrate_passes(
    passes: list[Pass],
    tracks: list[_Track],
    *,
    align: bool = True,
    offsets_s: tuple[int, ...] = (-4, -3, -2, -1, 0, 1, 2),
) -> tuple[Calibration, list[Pass]]:
    """Fit the model on training passes; return it and the (aligned) passes.

    Fits the clock offset (if ``align``) as the whole-second shift of the GPS
    columns that gives the smallest log-distance residual, then the
    log-distance model, the correlated share of the scatter (lag-1
    autocorrelation of the residuals, against the Gudmundson model with the
    default decorrelation distance), the lateral offset (median closest
    approach), the pass-to-pass spread of the intercept, and where the
    distance-smoothed RSSI peak lies relative to the closest approach.
    """
    best: tuple[float, float, list[Pass]] | None = None
    for off in offsets_s if align else (0,):
        shifted = [p.aligned(float(off), tr) for p, tr in zip(passes, tracks, strict=True)]
        m = calibrate(_concat(shifted, "dist_m"), _concat(shifted, "rssi_dbm"))
        if best is None or m.sigma_db < best[0] - 1e-9:
            best = (m.sigma_db, float(off), shifted)
    assert best is not None
    _, offset, aligned = best
    d = np.maximum(_concat(aligned, "dist_m"), 1.0)
    r = _concat(aligned, "rssi_dbm")
    base = calibrate(d, r)
    lateral = float(np.clip(np.median([p.dist_m.min() for p in aligned]), 1.0, 50.0))
    resid = [p.rssi_dbm - base.rssi_dbm(np.maximum(p.dist_m, 1.0)) for p in aligned]
    lag1 = [np.corrcoef(e[:-1], e[1:])[0, 1] for e in resid if e.size > 3 and np.std(e[:-1]) > 0]
    step_m = float(np.median(np.concatenate([np.abs(np.diff(p.odometer_m)) for p in aligned])))
    decor = PathLossModel().decorrelation_m
    rho1 = float(np.nanmedian(lag1)) if lag1 else 0.0
    shadow_fraction = float(np.clip(rho1 / math.exp(-step_m / decor), 0.0, 0.95))
    per_pass_bias = [float(np.mean(e)) for e in resid if e.size]
    intercept_sigma = float(np.std(per_pass_bias)) if len(per_pass_bias) > 1 else base.sigma_db
    model = PathLossModel(
        rssi_1m_dbm=base.rssi_1m_dbm,
        exponent=base.exponent,
        sigma_db=base.sigma_db,
        intercept_sigma_db=max(intercept_sigma, 0.5),
        lateral_offset_m=lateral,
        shadow_fraction=shadow_fraction,
        decorrelation_m=decor,
    )
    fit0 = FitParams()
    offs = []
    for p in aligned:
        k_min = int(np.argmin(p.dist_m))
        if 0 < k_min < len(p) - 1:
            offs.append(_smoothed_peak_position(p, fit0) - p.odometer_m[k_min])
    peak_offset = float(np.clip(np.median(offs), -50.0, 50.0)) if offs else 0.0
    fit = replace(fit0, peak_offset_m=peak_offset)
    return Calibration(model=model, fit=fit, clock_offset_s=offset), aligned


@dataclass(frozen=True)
class Track:
    """An estimator's output over one pass (shapes ``(k,)``)."""

    distance_m: FloatArray  # NaN where the estimator gives none
    direction_1s: npt.NDArray[np.int8]
    direction_3s: npt.NDArray[np.int8]


def run_estimator(
    name: str,
    passes: list[Pass],
    cal: Calibration,
    *,
    reference_rssi_dbm: float = REFERENCE_RSSI_DBM_DEFAULT,
    fir_order: int = paper.FIR_ORDER,
    direction_llr: float = 0.0,
) -> list[Track]:
    """Run one estimator over passes (each from a cold start).

    ``threshold`` (:func:`rfbump.ivu.ranging.threshold_distance_m`) and
    ``inversion`` (:func:`rfbump.ivu.ranging.inversion_distance_m`) read the
    eq. (6) filtered RSSI (order ``fir_order``) and call the direction from
    its trend (:func:`rfbump.ivu.filters.trend_direction`, 1 and 3 samples:
    1 s and 3 s at the logs' one row a second); ``threshold`` gives
    :math:`d_{ref}` at or above ``reference_rssi_dbm`` [dBm] and no distance
    below. ``fit`` (:class:`rfbump.ivu.ranging.RangeBank`) runs all passes
    side by side as a batch; ``direction_llr`` is its threshold for a call,
    the default 0 a hard (maximum-likelihood) call like the FIR trend's.
    """
    if name not in ESTIMATOR_NAMES:
        raise ParameterError("estimator", name, " | ".join(ESTIMATOR_NAMES))
    m = cal.model
    if name in ("threshold", "inversion"):
        out = []
        for p in passes:
            fir = moving_average(p.rssi_dbm, fir_order)
            if name == "inversion":
                dist = inversion_distance_m(fir, m)
            else:
                dist = threshold_distance_m(fir, m, reference_rssi_dbm)
            out.append(Track(dist, trend_direction(fir, 1), trend_direction(fir, 3)))
        return out
    # fit: all passes side by side as a batch of "vehicles".
    n = len(passes)
    k_max = max(len(p) for p in passes)
    bank = RangeBank.empty(n, cal.fit)
    dist = np.full((n, k_max), np.nan)
    dirs = np.zeros((n, k_max), dtype=np.int8)
    odo = np.zeros(n)
    rssi = np.zeros(n)
    for k in range(k_max):
        mask = np.array([k < len(p) for p in passes])
        for i in np.flatnonzero(mask):
            odo[i] = passes[i].odometer_m[k]
            rssi[i] = passes[i].rssi_dbm[k]
        bank.update(mask, odo, rssi, m, cal.fit)
        pos, _, _, _ = bank.rsu_position_m()
        along = pos - odo
        dist[mask, k] = np.hypot(along, m.lateral_offset_m)[mask]
        dirs[mask, k] = bank.direction(direction_llr)[mask]
    return [
        Track(dist[i, : len(p)], dirs[i, : len(p)], dirs[i, : len(p)]) for i, p in enumerate(passes)
    ]


@dataclass(frozen=True)
class ReplayResult:
    """Figures of one estimator on one pair."""

    estimator: str
    pair: str
    bands: list[dict[str, float | int | str | None]]
    direction_accuracy_1s: float
    direction_accuracy_3s: float
    passes: int
    samples: int
    clock_offset_s: list[float]
    model: list[dict[str, float]]

    def to_dict(self) -> dict[str, object]:
        """The JSON form (keys as documented for ``rfbump replay --json``)."""
        return {
            "estimator": self.estimator,
            "pair": self.pair,
            "bands": self.bands,
            "direction_accuracy_1s": self.direction_accuracy_1s,
            "direction_accuracy_3s": self.direction_accuracy_3s,
            "passes": self.passes,
            "samples": self.samples,
            "clock_offset_s": self.clock_offset_s,
            "calibration": self.model,
        }


def _direction_hits(
    p: Pass, call: npt.NDArray[np.int8], lag: int, min_radial_m: float
) -> list[bool]:
    hits: list[bool] = []
    for k in range(lag, len(p)):
        if p.time_s[k] - p.time_s[k - lag] > lag + 0.5:
            continue  # a gap: no L-second interval
        change = p.dist_m[k - lag] - p.dist_m[k]
        if abs(change) < min_radial_m:
            continue
        truth = 1 if change > 0 else -1
        hits.append(int(call[k]) == truth)
    return hits


def folds(n_passes: int) -> list[tuple[list[int], list[int]]]:
    """Two folds of pass indices (alternating passes): ``[(train, test), (test, train)]``."""
    even = list(range(0, n_passes, 2))
    odd = list(range(1, n_passes, 2))
    return [(even, odd), (odd, even)]


def replay(
    log: RssiLog,
    pair: str,
    estimator: str,
    *,
    align: bool = True,
    min_radial_m: float = 1.0,
    reference_rssi_dbm: float = REFERENCE_RSSI_DBM_DEFAULT,
) -> ReplayResult:
    """Two-fold replay of one estimator on one pair (see the module docstring)."""
    if estimator not in ESTIMATOR_NAMES:
        raise ParameterError("estimator", estimator, " | ".join(ESTIMATOR_NAMES))
    passes, tracks = extract_passes(log, pair)
    if len(passes) < 2:
        raise DataError(f"pair {pair!r}: {len(passes)} pass(es); need 2 to calibrate apart")
    errs: list[tuple[float, float]] = []
    hits1: list[bool] = []
    hits3: list[bool] = []
    offsets: list[float] = []
    models: list[dict[str, float]] = []
    n_eval = 0
    for train, test in folds(len(passes)):
        cal, _ = calibrate_passes(
            [passes[i] for i in train], [tracks[i] for i in train], align=align
        )
        offsets.append(cal.clock_offset_s)
        models.append(
            {
                "rssi_1m_dbm": round(cal.model.rssi_1m_dbm, 2),
                "exponent": round(cal.model.exponent, 3),
                "sigma_db": round(cal.model.sigma_db, 2),
                "intercept_sigma_db": round(cal.model.intercept_sigma_db, 2),
                "shadow_fraction": round(cal.model.shadow_fraction, 3),
                "lateral_offset_m": round(cal.model.lateral_offset_m, 2),
                "peak_offset_m": round(cal.fit.peak_offset_m, 2),
            }
        )
        ev = [passes[i].aligned(cal.clock_offset_s, tracks[i]) for i in test]
        out = run_estimator(estimator, ev, cal, reference_rssi_dbm=reference_rssi_dbm)
        for p, tr in zip(ev, out, strict=True):
            n_eval += len(p)
            ok = np.isfinite(tr.distance_m)
            errs += list(
                zip(
                    p.dist_m[ok].tolist(),
                    np.abs(tr.distance_m[ok] - p.dist_m[ok]).tolist(),
                    strict=True,
                )
            )
            hits1 += _direction_hits(p, tr.direction_1s, 1, min_radial_m)
            hits3 += _direction_hits(p, tr.direction_3s, 3, min_radial_m)
    e = np.array(errs) if errs else np.zeros((0, 2))
    bands: list[dict[str, float | int | str | None]] = []
    for lo, hi in BANDS_M:
        sel = (e[:, 0] >= lo) & (e[:, 0] < hi) if e.size else np.zeros(0, dtype=bool)
        v = e[sel, 1] if e.size else np.zeros(0)
        bands.append(
            {
                "band": f"{lo:g}-{hi:g}",
                "count": int(v.size),
                "median_m": round(float(np.median(v)), 2) if v.size else None,
                "p90_m": round(float(np.percentile(v, 90)), 2) if v.size else None,
            }
        )
    return ReplayResult(
        estimator=estimator,
        pair=pair,
        bands=bands,
        direction_accuracy_1s=round(float(np.mean(hits1)), 4) if hits1 else math.nan,
        direction_accuracy_3s=round(float(np.mean(hits3)), 4) if hits3 else math.nan,
        passes=len(passes),
        samples=n_eval,
        clock_offset_s=offsets,
        model=models,
    )
