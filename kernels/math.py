"""Small Warp functions shared by the stages: pinhole projection and its Jacobian."""

import warp as wp

Z_MIN = wp.constant(1.0e-3)
"""Depth [m] below which points are clamped onto a plane just in front of the camera."""


@wp.func
def project_point(x: wp.vec3, cam: wp.vec4) -> wp.vec2:
    """Pinhole projection [px] of a camera-frame point x [m]; cam = (fx, fy, cx, cy)."""
    z = wp.max(x[2], Z_MIN)
    return wp.vec2(cam[0] * x[0] / z + cam[2], cam[1] * x[1] / z + cam[3])


@wp.func
def project_jacobian_u(x: wp.vec3, cam: wp.vec4) -> wp.vec3:
    """Row d(u)/d(x) of the projection Jacobian [px/m]."""
    if x[2] < Z_MIN:
        return wp.vec3(0.0)
    z = x[2]
    return wp.vec3(cam[0] / z, 0.0, -cam[0] * x[0] / (z * z))


@wp.func
def project_jacobian_v(x: wp.vec3, cam: wp.vec4) -> wp.vec3:
    """Row d(v)/d(x) of the projection Jacobian [px/m]."""
    if x[2] < Z_MIN:
        return wp.vec3(0.0)
    z = x[2]
    return wp.vec3(0.0, cam[1] / z, -cam[1] * x[1] / (z * z))
