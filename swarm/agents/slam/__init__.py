"""Planar SLAM: EKF-SLAM (numpy) and incremental smoothing (GTSAM iSAM2) with NN/JCBB data association.

Modules: :mod:`~swarm.agents.slam.models` (motion and observation models, configuration and the estimator
protocol), :mod:`~swarm.agents.slam.association`, :mod:`~swarm.agents.slam.ekf`, :mod:`~swarm.agents.slam.isam2`,
:mod:`~swarm.agents.slam.datasets`, :mod:`~swarm.agents.slam.runner`, :mod:`~swarm.agents.slam.metrics` and
:mod:`~swarm.agents.slam.figures`. Nothing heavy is imported here.
"""
