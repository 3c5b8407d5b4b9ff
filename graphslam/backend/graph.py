"""The factor-graph smoother's public face: its configuration, builder and solvers.

The graph has one position X(k) and one INS bias B(k) per ping, one
variable L(j) per contact and one coefficient vector A(e) per sound speed
epoch. Per ping the builder adds: INS odometry from the previous ping (the
logged velocity integrated between the two ping times, corrected by B), the
bias random walk, the depth sensor, the velocimeter, any NAV fix taken at
that ping (with a tight prior β = 0 when fixes reset the INS, as in the
seed), and one ray-traced acoustic factor per FLS detection. Contacts are
identified by the sonar's track ids (``detection_id``) when it has them;
detections without an id (and false alarms) go through data association:
gating on the innovation distance to the known contacts, and new contacts
confirmed by repeated hits at one place (see ``GraphBuilder._associate``).
A new contact is initialized by inverting its return through the current
SSP estimate, with a weak prior, and Huber kernels limit what an outlier
can pull. The EOF basis comes from the log's
historical casts of the region the mission is in; the coefficients start
at their prior (zero: the regional mean profile).

Online and batch use exactly the same factors (:class:`GraphBuilder` makes
them once per ping), so the same log gives the same answer both ways within
solver tolerance. The estimator never sees the truth: it takes
``log.without_truth()``.

Where each part lives: :mod:`~graphslam.backend.config` (the options),
:mod:`~graphslam.backend.ssp_model` (EOF basis and epochs),
:mod:`~graphslam.backend.association` (gating and confirmation, shared with
the filters), :mod:`~graphslam.backend.builder` (one ping's factors),
:mod:`~graphslam.backend.online` (iSAM2 and fixed lag with recovery),
:mod:`~graphslam.backend.batch` (Levenberg-Marquardt) and
:mod:`~graphslam.backend.products` (the Estimate). This module only gathers
the names a user needs.
"""

from graphslam.backend.association import NEW_CONTACT_ID
from graphslam.backend.batch import (
    batch_ordering,
    build_batch,
    levenberg_marquardt,
    smooth_batch,
    with_acoustic,
)
from graphslam.backend.builder import FIX_RESET_SIGMA_MPS, REACQUIRED_VARIABLE, GraphBuilder
from graphslam.backend.config import RELINEARIZE_THRESHOLDS, SmootherConfig
from graphslam.backend.online import relinearization_thresholds, smooth_online
from graphslam.backend.ssp_model import build_ssp_model, choose_eof_group, eof_transfer

__all__ = [
    "FIX_RESET_SIGMA_MPS",
    "NEW_CONTACT_ID",
    "REACQUIRED_VARIABLE",
    "RELINEARIZE_THRESHOLDS",
    "GraphBuilder",
    "SmootherConfig",
    "batch_ordering",
    "build_batch",
    "build_ssp_model",
    "choose_eof_group",
    "eof_transfer",
    "levenberg_marquardt",
    "relinearization_thresholds",
    "smooth_batch",
    "smooth_online",
    "with_acoustic",
]
