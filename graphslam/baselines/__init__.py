"""The seed's estimators as baselines behind one contract (layer 5).

The ABE EKF (:mod:`.ekf`), the IMM (:mod:`.imm`) and FastSLAM
(:mod:`.fastslam`) read a mission log and return the same
:class:`~graphslam.backend.estimate.Estimate` as the factor-graph smoother,
through one :class:`~graphslam.baselines.contract.Estimator` contract, so
that every comparison is a side-by-side measurement on identical inputs.
"""
