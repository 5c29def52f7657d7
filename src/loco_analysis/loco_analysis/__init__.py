"""A run's analysis, without ROS: metrics from a bag read a chunk at a time (`analysis`), the figures (`plots`),
DIR/report.md and the end-of-run summary (`report`, `summary`), the robustness metrics (`robustness`), the
controllers' comparison (`comparison`), the studies (`damping_study`, `chattering_study`, `radius_study`) and the
one conversion to plain JSON types (`jsonsafe`)."""
