"""ROS-free library shared by the simulator, estimator and controller.

Everything here is plain numpy/scipy: parameters (Appendix B), the Polach
adhesion curve (2.11)-(2.14), the tractive effort curve (2.1)-(2.3), the
five-mass wheelset matrices (3.23)-(3.27), A.14-A.16, and the signal types a
PCC exchanges with the estimator and controller.
"""

AXLES = ("11", "12", "21", "22")
"""Per-axle array order: front bogie front, front bogie rear, rear bogie front, rear bogie rear."""
