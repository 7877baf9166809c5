"""A metric visual odometry on OpenCV, in the way an RGB-D SLAM starts:
ORB features, their depths back-projected at the first keyframe, and each
frame's pose by `solvePnPRansac` against its keyframe. No I/O: frames and
depth go in, camera poses come out (`orb_odometry.py` runs it in a flight).

Frames are the first camera's (C0): a pose is camera k relative to C0, as
ORB-SLAM's `CameraTrajectory.txt` has it. The ground is a plane; its normal
and distance in C0 come from the first depth image, and a new keyframe's
points are its rays' intersections with that plane from the tracked pose,
so the altimeter is never read again after the depth was made (eq. 12).
"""

import cv2
import numpy as np


class Settings:
    """The odometry's knobs, fixed before a flight."""

    def __init__(self, features=1000, ratio=0.8, min_inliers=20, keyframe_below=150, inlier_px=2.0):
        self.features = features
        # Lowe's ratio test on the two nearest descriptors
        self.ratio = ratio
        # fewer RANSAC inliers than this is a lost frame
        self.min_inliers = min_inliers
        # a frame tracked on fewer inliers than this becomes the keyframe
        self.keyframe_below = keyframe_below
        self.inlier_px = inlier_px


def intrinsics(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def rays(K, uv):
    """Unit-depth rays K⁻¹·(u, v, 1) of pixels `uv` (N×2), N×3."""
    h = np.hstack([uv, np.ones((len(uv), 1))])
    return h @ np.linalg.inv(K).T


def inverse_depth_at(depth, uv):
    """Bilinear inverse depth at sub-pixel `uv`: on a plane 1/z is affine in
    (u, v), so this is exact there; NaN where a neighbour has no depth."""
    h, w = depth.shape
    u, v = uv[:, 0], uv[:, 1]
    u0 = np.clip(np.floor(u).astype(int), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, h - 2)
    a, b = u - u0, v - v0
    inv = 1.0 / depth.astype(np.float64)
    return (
        inv[v0, u0] * (1 - a) * (1 - b)
        + inv[v0, u0 + 1] * a * (1 - b)
        + inv[v0 + 1, u0] * (1 - a) * b
        + inv[v0 + 1, u0 + 1] * a * b
    )


def fit_plane(points):
    """The plane n·X + d = 0 through `points` (N×3, least squares), with n
    pointing to the side of the origin (the camera's): (n, d), d > 0."""
    c = points.mean(axis=0)
    # the scatter's eigenvector of the smallest eigenvalue (3×3, not an N×N SVD)
    _, vecs = np.linalg.eigh((points - c).T @ (points - c))
    n = vecs[:, 0]
    if np.dot(n, -c) < 0:
        n = -n
    return n, -float(np.dot(n, c))


def quaternion(R):
    """(qx, qy, qz, qw) of rotation matrix R, qw ≥ 0."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q if q[3] >= 0 else -q


class OrbOdometry:
    """Frame-to-keyframe tracking on ORB features."""

    def __init__(self, K, settings=None):
        self.K = K
        self.s = settings or Settings()
        self.orb = cv2.ORB_create(nfeatures=self.s.features)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        # the ground in C0: (n, d) with n·X + d = 0
        self.plane = None
        # the keyframe: its descriptors and their points in C0
        self.kf_des = None
        self.kf_points = None
        self.keyframes = 0
        # the last pose found: (R_0k, c_k), camera k's axes and centre in C0
        self.pose = None

    @property
    def initialised(self):
        return self.plane is not None

    def initialise(self, gray, depth):
        """The first keyframe, from a frame and its depth image (metres,
        NaN where no ground): False if too few of its features have depth."""
        h, w = depth.shape
        vs, us = np.mgrid[4:h - 4:8, 4:w - 4:8]
        grid = np.stack([us.ravel(), vs.ravel()], axis=1).astype(np.float64)
        z = depth[vs.ravel(), us.ravel()].astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        if ok.sum() < 100:
            return False
        plane = fit_plane(rays(self.K, grid[ok]) * z[ok, None])
        kps, des = self.orb.detectAndCompute(gray, None)
        if des is None:
            return False
        uv = np.array([k.pt for k in kps])
        inv = inverse_depth_at(depth, uv)
        ok = np.isfinite(inv) & (inv > 0)
        if ok.sum() < self.s.min_inliers:
            return False
        self.plane = plane
        self.kf_des = des[ok]
        self.kf_points = rays(self.K, uv[ok]) / inv[ok, None]
        self.pose = (np.eye(3), np.zeros(3))
        self.keyframes = 1
        return True

    def track(self, gray):
        """This frame's pose (R_0k, c_k), or None if lost; a frame tracked on
        few inliers becomes the keyframe."""
        kps, des = self.orb.detectAndCompute(gray, None)
        if des is None or len(kps) < self.s.min_inliers:
            return None
        pairs = self.matcher.knnMatch(des, self.kf_des, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.s.ratio * p[1].distance]
        if len(good) < self.s.min_inliers:
            return None
        obj = self.kf_points[[m.trainIdx for m in good]]
        img = np.array([kps[m.queryIdx].pt for m in good])
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            self.K,
            None,
            iterationsCount=200,
            reprojectionError=self.s.inlier_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not found or inliers is None or len(inliers) < self.s.min_inliers:
            return None
        i = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[i], img[i], self.K, None, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        # x_k = R·X_0 + t: camera k's axes in C0 are Rᵀ, its centre −Rᵀ·t
        pose = (R.T, -R.T @ tvec.ravel())
        self.pose = pose
        if len(i) < self.s.keyframe_below:
            self._keyframe(kps, des, pose)
        return pose

    def _keyframe(self, kps, des, pose):
        """The frame's features as the new keyframe's points: their rays from
        the tracked pose, met with the ground."""
        R, c = pose
        n, d = self.plane
        r0 = rays(self.K, np.array([k.pt for k in kps])) @ R.T
        along = r0 @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -(d + np.dot(n, c)) / along
        ok = np.isfinite(s) & (s > 0)
        if ok.sum() < self.s.min_inliers:
            return
        self.kf_des = des[ok]
        self.kf_points = c + r0[ok] * s[ok, None]
        self.keyframes += 1

    def height_of(self, pose):
        """Camera k's distance to the ground [m]."""
        n, d = self.plane
        return float(np.dot(n, pose[1]) + d)

    def tum_line(self, t, pose, shift=None):
        """TUM's `t tx ty tz qx qy qz qw`; `shift` (in C0) moves the origin
        to another camera of C0's orientation."""
        R, c = pose
        c = c if shift is None else c + shift
        q = quaternion(R)
        return f"{t:.6f} {c[0]:.9f} {c[1]:.9f} {c[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
