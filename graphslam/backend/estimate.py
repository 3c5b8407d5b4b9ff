"""What every estimator returns: the products, each with its uncertainty.

One record for the factor-graph smoother and the EKF / IMM / FastSLAM
baselines alike, so that metrics, charts and comparison studies treat them
the same way. Plain arrays only (it pickles, and it is what studies store).
How the numbers were obtained is the estimator's business; what they mean
against truth is :mod:`graphslam.backend.metrics`'.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, kw_only=True, eq=False)
class Estimate:
    """An estimator's products at the ping times.

    Attributes
    ----------
    method : str
        Estimator name ("isam2", "batch", "abe-ekf", "imm", "fastslam", ...).
    time_s : ndarray, shape (K,)
        Ping times (s).
    position_m : ndarray, shape (K, 3)
        Sonar position (east, north, depth) at each ping (m).
    position_cov_m2 : ndarray, shape (K, 3, 3)
        Its covariance (marginal at each ping, m²).
    bias_mps : ndarray, shape (K, 2)
        INS velocity bias β (east, north) at each ping (m/s).
    bias_cov : ndarray, shape (K, 2, 2)
        Its covariance ((m/s)²).
    contact_id : ndarray of int, shape (J,)
        Contact labels (the detection ids, or the estimator's own tracks).
    contact_m : ndarray, shape (J, 3)
        Contact positions (east, north, depth) (m).
    contact_cov_m2 : ndarray, shape (J, 3, 3)
    ssp_depth_m : ndarray, shape (M,)
        Depth grid of the estimated sound speed profile.
    ssp_speed_mps : ndarray, shape (E, M)
        Estimated profile per SSP epoch (m/s).
    ssp_sigma_mps : ndarray, shape (E, M)
        Its 1σ at each depth (m/s).
    ssp_epoch_of_ping : ndarray of int, shape (K,)
        Which epoch each ping used.
    eof_coefficients : ndarray, shape (E, k)
        EOF coefficients per epoch (m/s); empty (E, 0) without EOFs.
    eof_cov : ndarray, shape (E, k, k)
    latency_s : ndarray, shape (K,)
        Wall-clock time the estimator spent on each ping (online methods),
        NaN where not measured.
    run_time_s : float
        Total wall-clock time.
    info : dict
        Free-form diagnostics (solver used, recoveries, rejected measurements).
    """

    method: str
    time_s: np.ndarray
    position_m: np.ndarray
    position_cov_m2: np.ndarray
    bias_mps: np.ndarray
    bias_cov: np.ndarray
    contact_id: np.ndarray
    contact_m: np.ndarray
    contact_cov_m2: np.ndarray
    ssp_depth_m: np.ndarray
    ssp_speed_mps: np.ndarray
    ssp_sigma_mps: np.ndarray
    ssp_epoch_of_ping: np.ndarray
    eof_coefficients: np.ndarray
    eof_cov: np.ndarray
    latency_s: np.ndarray
    run_time_s: float = float("nan")
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = np.asarray(self.time_s).size
        shapes = {
            "position_m": (k, 3),
            "position_cov_m2": (k, 3, 3),
            "bias_mps": (k, 2),
            "bias_cov": (k, 2, 2),
            "ssp_epoch_of_ping": (k,),
            "latency_s": (k,),
        }
        for name in (
            "time_s",
            *shapes,
            "contact_id",
            "contact_m",
            "contact_cov_m2",
            "ssp_depth_m",
            "ssp_speed_mps",
            "ssp_sigma_mps",
            "eof_coefficients",
            "eof_cov",
        ):
            dtype = int if name in ("contact_id", "ssp_epoch_of_ping") else float
            arr = np.array(getattr(self, name), dtype=dtype)
            if name in shapes and arr.shape != shapes[name]:
                raise ValueError(f"Estimate.{name} has shape {arr.shape}, expected {shapes[name]}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        j = self.contact_id.size
        for name, shape in (("contact_m", (j, 3)), ("contact_cov_m2", (j, 3, 3))):
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"Estimate.{name} has shape {getattr(self, name).shape}, expected {shape}"
                )
