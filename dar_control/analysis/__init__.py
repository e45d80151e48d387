"""Run analysis: the sampled-run container, Table-V metrics and tables.

Plain numpy (no rclpy), shared by the offline simulator, the ROS session and
the analysis tool (STYLE §1).
"""
from .metrics import (StepMetrics, fault_deviation, iae, itae, max_abs, peak_abs,
                      recovery_band, recovery_time, rms, run_metrics, step_metrics,
                      total_variation)
from .windowed import (error_settling_time, residual_peak_to_peak, tail_max_abs, tail_rms,
                       window_max_abs, window_peak_to_peak, window_rms)
from .run import JOINT_NAMES, RunData, Segment

__all__ = [
    "JOINT_NAMES", "RunData", "Segment", "StepMetrics", "fault_deviation", "iae", "itae",
    "max_abs", "peak_abs", "recovery_band", "recovery_time", "rms", "run_metrics",
    "step_metrics", "total_variation", "error_settling_time", "residual_peak_to_peak", "tail_max_abs",
    "tail_rms", "window_max_abs", "window_peak_to_peak", "window_rms",
]
