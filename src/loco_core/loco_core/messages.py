"""Conversions between the core signal types and the ROS messages of docs/interfaces.md.

Written once for two class systems with the same field layout: rosbags'
typestore classes (offline bags, analysis) and rclpy's generated classes (the
nodes). A `types` argument maps a full type name such as
"sensor_msgs/msg/JointState" to its class; both systems construct messages from
keyword arguments. Nothing here imports rclpy.

Sign conventions at the message boundary (docs/interfaces.md): the IMU follows
REP 103/145 (y left, z up), so its pitch is the negative of the seed's nose-up
angle beta + theta_V, and linear_acceleration.x is specific force. The PCC's
IMU removes gravity with its own attitude, so the acceleration the estimator
gets back is a = f_x - g sin(beta + theta_V) with the attitude it published.
"""

from __future__ import annotations

import math
from typing import Any, Callable, TypeVar

import numpy as np

from loco_core.signals import ESTIMATOR_CODES, Estimate, Measurements, TorqueCommand

TypeResolver = Callable[[str], Any]
"""Full type name -> message class (rosbags' or rclpy's): the messages it builds are of either system, typed Any."""
MOTOR_NAMES = ["motor_11", "motor_12", "motor_21", "motor_22"]
RADAR_INVALID_VARIANCE = -1.0
DIAGNOSTIC_LEVELS = ("OK", "WARN", "ERROR", "STALE")
"""diagnostic_msgs/DiagnosticStatus's level names, lowest first (the PCC link's states, loco_pcc_bridge.link)."""

TRUTH_SCALARS = ("position", "velocity", "acceleration", "rail_angle", "body_pitch", "coupler_force", "wagon_velocity")
TRUTH_AXLES = (
    "adhesion_force",
    "normal_force",
    "adhesion_coefficient",
    "slip_ratio",
    "slip_velocity",
    "wheel_surface_velocity",
    "wheel_left_velocity",
    "wheel_right_velocity",
    "motor_velocity",
    "motor_torque",
    "torque_command",
)
ESTIMATE_SCALARS = ("velocity", "acceleration", "rail_angle", "coupler_force")
ESTIMATE_AXLES = ("adhesion_force", "normal_force", "adhesion_coefficient", "slip_ratio", "wheel_surface_velocity")


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    return int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000)


def stamp_of(msg: Any) -> int:
    """Nanoseconds of a message's header stamp."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def header(types: TypeResolver, stamp_ns: int, frame_id: str = "base_link") -> Any:
    sec, nanosec = split_stamp(stamp_ns)
    return types("std_msgs/msg/Header")(
        stamp=types("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def clock_msg(types: TypeResolver, stamp_ns: int) -> Any:
    """rosgraph_msgs/Clock of a stamp (the sim node's /clock)."""
    sec, nanosec = split_stamp(stamp_ns)
    return types("rosgraph_msgs/msg/Clock")(clock=types("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec))


def sim_status_msg(types: TypeResolver, stamp_ns: int, timing_mode: int, **fields: Any) -> Any:
    """loco_msgs/SimStatus: `fields` are its counters (period, deadline_misses, last_latency_s, fallback_active)."""
    return types("loco_msgs/msg/SimStatus")(header=header(types, stamp_ns, ""), timing_mode=timing_mode, **fields)


def set_stamp(msg: Any, stamp_ns: int) -> None:
    """Write a message's header stamp in place."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_stamp(stamp_ns)


def _vector3(types: TypeResolver, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return types("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


# The builders below take `reuse`: a message the same builder returned before, updated in
# place and returned (the nodes publish one per PCC period; rclpy copies it at publish, and
# building the nested Header/Vector3 objects anew costs more than the conversion itself).
# Without it a fresh message is built (rosbags classes, tests). Either way the same lines
# write the per-sample fields.


# ------------------------------------------------------------------ sensors
def motor_feedback_msg(types: TypeResolver, m: Measurements, reuse: Any = None) -> Any:
    msg = (
        reuse
        if reuse is not None
        else types("sensor_msgs/msg/JointState")(
            header=header(types, 0),
            name=list(MOTOR_NAMES),
            position=np.zeros(0),
            velocity=np.zeros(4),
            effort=np.zeros(4),
        )
    )
    set_stamp(msg, m.stamp_ns)
    msg.velocity = np.asarray(m.motor_velocity, dtype=float)
    msg.effort = np.asarray(m.motor_torque, dtype=float)
    return msg


def radar_msg(types: TypeResolver, speed: float, stamp_ns: int, variance: float, reuse: Any = None) -> Any:
    msg = (
        reuse
        if reuse is not None
        else types("geometry_msgs/msg/TwistWithCovarianceStamped")(
            header=header(types, 0, "radar_link"),
            twist=types("geometry_msgs/msg/TwistWithCovariance")(
                twist=types("geometry_msgs/msg/Twist")(linear=_vector3(types), angular=_vector3(types)),
                covariance=np.zeros(36),
            ),
        )
    )
    valid = math.isfinite(speed)
    set_stamp(msg, stamp_ns)
    msg.twist.twist.linear.x = float(speed) if valid else 0.0
    msg.twist.covariance[0] = variance if valid else RADAR_INVALID_VARIANCE
    return msg


def imu_msg(
    types: TypeResolver,
    m: Measurements,
    g: float,
    pitch_variance: float = 0.0,
    rate_variance: float = 0.0,
    accel_variance: float = 0.0,
    reuse: Any = None,
) -> Any:
    """sensor_msgs/Imu from the seed's IMU quantities (pitch nose-up = beta + theta_V)."""
    msg = (
        reuse
        if reuse is not None
        else types("sensor_msgs/msg/Imu")(
            header=header(types, 0, "imu_link"),
            orientation=types("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=_vector3(types),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=_vector3(types),
            linear_acceleration_covariance=np.zeros(9),
        )
    )
    set_stamp(msg, m.stamp_ns)
    for covariance, variance in (
        (msg.orientation_covariance, pitch_variance),
        (msg.angular_velocity_covariance, rate_variance),
        (msg.linear_acceleration_covariance, accel_variance),
    ):
        covariance[0] = covariance[4] = covariance[8] = variance
    (
        msg.orientation.y,
        msg.orientation.w,
        msg.angular_velocity.y,
        msg.linear_acceleration.x,
        msg.linear_acceleration.z,
    ) = imu_wire(m.pitch, m.pitch_rate, m.acceleration, g)
    return msg


def imu_wire(pitch: float, pitch_rate: float, acceleration: float, g: float) -> tuple[float, ...]:
    """(orientation.y, orientation.w, angular_velocity.y, linear_acceleration.x, .z) of an Imu message.

    From the seed's nose-up pitch beta + theta_V: REP 103's rotation about +y (left) is
    nose-down, and the accelerometer measures specific force (gravity included).
    """
    rep_pitch = -pitch
    return (
        math.sin(rep_pitch / 2.0),
        math.cos(rep_pitch / 2.0),
        -float(pitch_rate),
        acceleration + g * math.sin(pitch),
        g * math.cos(pitch),
    )


def imu_pitch(msg: Any) -> float:
    """The seed's nose-up body angle beta + theta_V from an Imu orientation (pure pitch assumed)."""
    q = msg.orientation
    return _pitch_from_quaternion(q.x, q.y, q.z, q.w)


def _pitch_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    sine = 2.0 * (w * y - z * x)
    if not math.isfinite(sine):
        return math.nan  # min/max would turn NaN into a valid-looking angle
    return -math.asin(max(-1.0, min(1.0, sine)))


def imu_received(y: float, w: float, rate_y: float, accel_x: float, g: float) -> tuple[float, float, float]:
    """(pitch, pitch_rate, acceleration) the estimator takes from Imu fields (pure pitch: x = z = 0)."""
    pitch = _pitch_from_quaternion(0.0, y, 0.0, w)
    return pitch, -float(rate_y), float(accel_x) - g * math.sin(pitch)


def as_received(m: Measurements, g: float) -> Measurements:
    """`m` as the estimator node receives it: the IMU quantities through the Imu message's fields.

    The offline loop feeds its estimators this, so that they see bit for bit what the node's
    estimator sees (the Imu encoding rounds at about one ulp).
    """
    y, w, rate_y, accel_x, _ = imu_wire(m.pitch, m.pitch_rate, m.acceleration, g)
    pitch, pitch_rate, acceleration = imu_received(y, w, rate_y, accel_x, g)
    return Measurements(
        m.stamp_ns, m.motor_velocity, m.motor_torque, m.radar_speed, m.radar_stamp_ns, acceleration, pitch, pitch_rate
    )


def motor_feedback_arrays(joint_state: Any) -> tuple[np.ndarray, np.ndarray]:
    """(velocity, effort) of a motor-feedback JointState; a field without four entries becomes NaN (invalid)."""
    velocity = np.asarray(joint_state.velocity, dtype=float)
    effort = np.asarray(joint_state.effort, dtype=float)
    if velocity.shape != (4,):
        velocity = np.full(4, np.nan)
    if effort.shape != (4,):
        effort = np.full(4, np.nan)
    return velocity, effort


def measurements_from_msgs(joint_state: Any, radar: Any | None, imu: Any | None, g: float) -> Measurements:
    """Measurements for the estimator from the latest motor feedback, radar and IMU messages.

    A missing radar/IMU message, an invalid radar sample (covariance[0] < 0), or
    a NaN field leaves the quantity NaN, which the estimator flags.
    """
    velocity, effort = motor_feedback_arrays(joint_state)
    m = Measurements(stamp_ns=stamp_of(joint_state), motor_velocity=velocity, motor_torque=effort)
    if radar is not None and radar.twist.covariance[0] >= 0.0:
        m.radar_speed = float(radar.twist.twist.linear.x)
        m.radar_stamp_ns = stamp_of(radar)
    if imu is not None:
        m.pitch = imu_pitch(imu)  # the arithmetic of imu_received (x = z = 0 gives the same bits)
        m.pitch_rate = -float(imu.angular_velocity.y)
        m.acceleration = float(imu.linear_acceleration.x) - g * math.sin(m.pitch)
    else:
        m.pitch = m.pitch_rate = m.acceleration = float("nan")
    return m


def sensor_msgs(
    types: TypeResolver, meas: Measurements, g: float, noise: Any, radar_new: bool, last: dict[str, Any]
) -> list[tuple[str, Any]]:
    """One PCC sample's sensor messages in publish order: the radar (when its sample is new), imu,
    motor_feedback (the tick the estimator and controller fire on). `noise` (loco_core.scenario.Noise)
    gives the covariances; the messages of `last` are updated in place and `last` is updated."""
    out: list[tuple[str, Any]] = []
    if radar_new:
        out.append(
            (
                "radar/ground_speed",
                radar_msg(
                    types,
                    meas.radar_speed,
                    meas.radar_stamp_ns,
                    noise.radar_speed_mps**2,
                    reuse=last.get("radar/ground_speed"),
                ),
            )
        )
    out.append(
        (
            "imu",
            imu_msg(
                types,
                meas,
                g,
                noise.pitch_rad**2,
                noise.pitch_rate_radps**2,
                noise.acceleration_mps2**2,
                reuse=last.get("imu"),
            ),
        )
    )
    out.append(("motor_feedback", motor_feedback_msg(types, meas, reuse=last.get("motor_feedback"))))
    last.update(out)
    return out


def notch_msg(types: TypeResolver, stamp_ns: int, notch: int) -> Any:
    return types("loco_msgs/msg/NotchCommand")(header=header(types, stamp_ns), notch=int(notch))


# ------------------------------------------------------- estimate, command
def estimate_msg(types: TypeResolver, e: Estimate, estimator: str = "simplified", reuse: Any = None) -> Any:
    msg = (
        reuse
        if reuse is not None
        else types("loco_msgs/msg/AdhesionEstimate")(
            header=header(types, 0),
            estimator=ESTIMATOR_CODES[estimator],
            status=0,
            **{name: 0.0 for name in ESTIMATE_SCALARS},
            **{name: np.zeros(4) for name in ESTIMATE_AXLES},
        )
    )
    set_stamp(msg, e.stamp_ns)
    msg.status = int(e.status)
    return _copy_fields(msg, e, ESTIMATE_SCALARS, ESTIMATE_AXLES, np.asarray)


def estimate_from_msg(msg: Any) -> Estimate:
    return _copy_fields(
        Estimate(stamp_ns=stamp_of(msg), status=int(msg.status)), msg, ESTIMATE_SCALARS, ESTIMATE_AXLES, np.array
    )


_Target = TypeVar("_Target")


def _copy_fields(
    target: _Target, source: Any, scalars: tuple[str, ...], axles: tuple[str, ...], as_array: Callable[..., np.ndarray]
) -> _Target:
    """target.<name> = source.<name> as float (scalars) or float array (per-axle fields); returns target."""
    for name in scalars:
        setattr(target, name, float(getattr(source, name)))
    for name in axles:
        setattr(target, name, as_array(getattr(source, name), dtype=float))
    return target


def torque_command_msg(types: TypeResolver, c: TorqueCommand, reuse: Any = None) -> Any:
    msg = (
        reuse
        if reuse is not None
        else types("loco_msgs/msg/TorqueCommand")(
            header=header(types, 0),
            torque_setpoint=np.zeros(4),
            reaction_torque=0.0,
            slip_ratio_reference=0.0,
            detected_adhesion_level=0,
            mode=0,
            fault_flags=0,
        )
    )
    set_stamp(msg, c.stamp_ns)
    msg.torque_setpoint = np.asarray(c.torque_setpoint, dtype=float)
    msg.reaction_torque = float(c.reaction_torque)
    msg.slip_ratio_reference = float(c.slip_ratio_reference)
    msg.detected_adhesion_level = int(c.detected_level)
    msg.mode = int(c.mode)
    msg.fault_flags = int(c.fault_flags)
    return msg


def torque_command_from_msg(msg: Any) -> TorqueCommand:
    return TorqueCommand(
        stamp_ns=stamp_of(msg),
        torque_setpoint=np.array(msg.torque_setpoint, dtype=float),
        reaction_torque=float(msg.reaction_torque),
        slip_ratio_reference=float(msg.slip_ratio_reference),
        detected_level=int(msg.detected_adhesion_level),
        mode=int(msg.mode),
        fault_flags=int(msg.fault_flags),
    )


# ------------------------------------------------------------ ground truth
def ground_truth_msg(types: TypeResolver, truth: Any, reuse: Any = None) -> Any:
    """SimGroundTruth from an object with the SimGroundTruth field names (loco_sim.simulator.SimTruth)."""
    msg = (
        reuse
        if reuse is not None
        else types("loco_msgs/msg/SimGroundTruth")(
            header=header(types, 0),
            adhesion_level=0,
            sim_flags=0,
            **{name: 0.0 for name in TRUTH_SCALARS},
            **{name: np.zeros(4) for name in TRUTH_AXLES},
        )
    )
    set_stamp(msg, truth.stamp_ns)
    msg.adhesion_level = int(truth.adhesion_level)
    msg.sim_flags = int(truth.sim_flags)
    return _copy_fields(msg, truth, TRUTH_SCALARS, TRUTH_AXLES, np.asarray)


def diagnostic_level_names(types: TypeResolver) -> dict[int, str]:
    """DiagnosticStatus level -> its name (DIAGNOSTIC_LEVELS), from the message type's constants."""
    status = types("diagnostic_msgs/msg/DiagnosticStatus")
    return {int(getattr(status, name)): name for name in DIAGNOSTIC_LEVELS}
