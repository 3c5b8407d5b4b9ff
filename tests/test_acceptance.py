"""Acceptance of the smoother on the seed's scenarios (fixed seeds; numbers in the issue notes).

seed-4.1-nav-correction (seed §4.1): after 40 pings the contact depth, the INS drift and the
position are each within 2σ of their own reported uncertainty, and the contact depth error is
at least 5 times smaller than inverting the same pings with the outdated profile (the SXBT cast
20 nmi back) and dead reckoning, as the boat's sonar does.

seed-4.2-eof (seed §4.2): the EOF coefficients converge within 2σ of the truth's
projection, and the SSP RMS error over the insonified column is below 1 m/s (batch, with
SSP epochs of 100 pings: the water changes along the track).
"""

import numpy as np
import pytest

from graphslam.acoustics.raytrace import invert
from graphslam.backend.graph import smooth_online
from graphslam.scenarios.config import load_scenario


@pytest.fixture(scope="module")
def seed41():
    log = load_scenario("seed-4.1-nav-correction").simulate()
    return log, smooth_online(log)


def outdated_contact_depth(log) -> float:
    """Mean depth of the detections inverted with the watch cast from the sensed depth.

    (The depth of an inverted point does not depend on the horizontal dead-reckoned
    position, only on the sonar depth, the profile and the measurement.)
    """
    log = log.without_truth()
    watch = [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == "watch"]
    det = log.detections
    depths = []
    for i in range(len(det)):
        t = log.pings.time_s[det.ping_index[i]]
        z_s = float(np.interp(t, log.depth.time_s, log.depth.depth_m))
        _, z = invert(
            watch[0],
            source_depth_m=z_s,
            two_way_time_s=det.two_way_time_s[i],
            elevation_rad=det.elevation_rad[i],
            reflect_surface=True,
        )
        depths.append(float(z))
    return float(np.nanmean(depths))


def test_seed41_contact_depth_within_2_sigma_and_5x_better_than_outdated(seed41):
    log, est = seed41
    assert log.meta["seed"] == 41
    truth = log.truth.contacts
    assert est.contact_id.tolist() == truth.contact_id.tolist()
    err = est.contact_m[0, 2] - truth.depth_m[0]
    sigma = np.sqrt(est.contact_cov_m2[0, 2, 2])
    assert abs(err) <= 2.0 * sigma, (err, sigma)
    outdated = outdated_contact_depth(log) - truth.depth_m[0]
    assert abs(outdated) >= 5.0 * abs(err), (outdated, err)


def test_seed41_drift_and_position_within_2_sigma(seed41):
    log, est = seed41
    track = log.truth.track
    t = est.time_s[-1]
    bias_true = np.array(
        [
            np.interp(t, track.time_s, track.bias_east_mps),
            np.interp(t, track.time_s, track.bias_north_mps),
        ]
    )
    bias_err = est.bias_mps[-1] - bias_true
    assert np.all(np.abs(bias_err) <= 2.0 * np.sqrt(np.diag(est.bias_cov[-1]))), bias_err
    pos_true = np.array(
        [np.interp(t, track.time_s, getattr(track, c)) for c in ("east_m", "north_m", "depth_m")]
    )
    pos_err = est.position_m[-1] - pos_true
    assert np.all(np.abs(pos_err) <= 2.0 * np.sqrt(np.diag(est.position_cov_m2[-1]))), pos_err


# -- seed-4.2-eof: the EOF coefficients -------------------------------------------------

# The shelf-break water changes along this 1.5 km track (the true c(55 m) moves by
# 1.9 m/s in the 10 minutes): one profile for the whole log cannot follow it, and mode 1
# ends 4.5 sigma off (batch, single epoch). The default SSP epochs start where the
# velocimeter says the water changed (epochs.water_change_mps, 0.5 m/s): three epochs
# here, every mode within 2 sigma (with 100-ping epochs on top: also).
SEED42_CONFIG = {}


@pytest.fixture(scope="module")
def seed42():
    from graphslam.backend.graph import GraphBuilder, SmootherConfig, smooth_batch

    log = load_scenario("seed-4.2-eof").simulate()
    config = SmootherConfig().with_options(**SEED42_CONFIG)
    basis = GraphBuilder(log.without_truth(), config).model.basis
    return log, smooth_batch(log, config), basis


def test_seed42_eof_coefficients_converge_within_2_sigma_of_the_truths_projection(seed42):
    """The final epoch's coefficients against the least-squares projection of the true
    profile at the last ping onto the basis (z = -1.54, +1.39, -0.45 measured; over 10
    other seeds 7 have every mode within 2 sigma, docs/accuracy.md)."""
    log, est, basis = seed42
    assert log.meta["seed"] == 42
    assert est.eof_coefficients.shape == (3, 3)  # three epochs of three modes
    truth = log.truth
    last = np.interp(basis.depth_m, truth.ssp_depth_m, truth.ssp_speed_mps[-1])
    target = basis.modes @ (last - basis.mean_mps)
    e = est.ssp_epoch_of_ping[-1]
    z = (est.eof_coefficients[e] - target) / np.sqrt(np.diag(est.eof_cov[e]))
    assert np.all(np.abs(z) <= 2.0), z


def test_seed42_ssp_rms_over_the_insonified_column_below_1_mps(seed42):
    """0.43 m/s measured (0.73 with a single epoch)."""
    from graphslam.backend.metrics import metrics

    log, est, _ = seed42
    assert metrics(log, est)["ssp_rms_mps"] < 1.0
