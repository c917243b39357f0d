"""navcore — the numerical core of insgps: earth model, rotations, strapdown, IMU error
models, the simulator, Kalman filters and Allan variance.

numpy + numba only: no files, no MCAP, no polars, no printing. ``pipeline`` imports
``navcore``; never the reverse. Importing it changes nothing outside it: numba, llvmlite,
the import system and the process's settings stay as they were (the ``insgps`` processes tune
them themselves, :mod:`pipeline.runtime`).

Conventions (written once, here)
--------------------------------
Frames
    ``i``  inertial;  ``e``  Earth-centred Earth-fixed (WGS84);
    ``n``  local-level navigation frame, North-East-Down (NED);
    ``b``  body frame, forward-right-down (x forward, y right, z down);
    ``v``  vehicle frame (forward-right-down of the vehicle, differs from ``b`` by the
    IMU mounting rotation ``C_vb``).
Rotation naming
    Target first, so letters cancel: ``v_n = C_nb @ v_b``; ``C_en @ C_nb == C_eb``.
    ``q_nb`` is the quaternion of ``C_nb``. Rates: ``omega_ie_n`` (Earth rate in n),
    ``omega_en_n`` (transport rate in n), ``omega_ib_b`` (body rate measured by the gyros).
    Lever arms: ``lever_arm_b`` (IMU to antenna, body axes, metres).
Quaternions
    Scalar first ``[w, x, y, z]``, Hamilton product, ``q_nb ⊗ v_b ⊗ q_nb* = v_n``.
    (Rerun wants ``x, y, z, w``: converted at the edge, in ``pipeline``.)
Euler angles
    ``(roll, pitch, yaw)`` = ``(phi, theta, psi)``, aerospace ZYX sequence:
    ``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. Yaw is the heading from north, positive
    clockwise seen from above, wrapped to (-pi, pi].
Units
    SI and radians inside: m, m/s, m/s^2, rad, rad/s, s. Degrees, g, deg/h, ppm, knots only
    at the edges (config, schemas, labels), converted by constants in :mod:`navcore.ins.units`
    whose names carry both units (``DEG_TO_RAD``, ``DEG_PER_H_TO_RAD_PER_S``).
    Geodetic position: latitude and longitude in radians, ellipsoidal height in metres.
Array shapes
    Time first: ``(N, 3)`` vectors, ``(N, 3, 3)`` matrices, ``(N, 4)`` quaternions,
    ``(N, n_states)`` filter states, ``(N, n, n)`` covariances. One canonical shape per
    function; a variant gets its own named function.
IMU samples
    Increments over one sample period: ``dtheta_b`` (rad) and ``dv_b`` (m/s), sample ``k``
    covering ``(t[k-1], t[k]]``. The BP3010 delivers increments at 64 Hz (``h_N = 1/64 s``).
Time base
    navcore takes float seconds relative to an explicit ``t0_ns`` chosen by the caller
    (``t = (t_ns - t0_ns) * 1e-9``); the pipeline and MCAP use int64 nanoseconds (UTC,
    suffix ``_ns``). A log time is never the wall clock.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
