//! Vision in the loop (Section 3.3): the camera model, the synthetic depth
//! image of eq. 12 and frames of a textured ground rendered from the same
//! rays. Pure: every function writes into a slice it is given (a sample's
//! loan, in the processes) and does no I/O.

pub mod camera;
pub mod depth;
pub mod external;
pub mod features;
pub mod odometry;
pub mod pnp;
pub mod render;
pub mod tum;

#[cfg(test)]
mod tests {
    use super::camera::{project, ray, CameraConfig, CameraPose};
    use super::depth::DEPTH_SCALE;
    use super::render::{TextureConfig, TextureKind};
    use super::*;
    use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, Vector3};

    fn level(h: f64) -> (CameraConfig, CameraPose) {
        let cfg = CameraConfig::default();
        let pose = CameraPose::of_vehicle(&cfg, Vector3::new(0.3, -0.2, h));
        (cfg, pose)
    }

    /// A small deterministic generator for the random poses.
    struct Draw(u64);
    impl Draw {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, a: f64, b: f64) -> f64 {
            a + (b - a) * self.next()
        }
    }

    #[test]
    fn every_valid_pixel_back_projects_onto_the_ground_and_projects_back() {
        for h in [0.05, 0.8, 3.0] {
            let (cfg, pose) = level(h);
            let mut valid = 0;
            for v in 0..cfg.height {
                for u in 0..cfg.width {
                    let (u, v) = (u as f64, v as f64);
                    let Some(d) = depth::at_pixel(&cfg, &pose, h, u, v) else {
                        continue;
                    };
                    valid += 1;
                    let p = pose.centre + pose.r_wc * (ray(&cfg, u, v) * d);
                    assert!(
                        p.z.abs() <= 1e-9 * h,
                        "pixel ({u}, {v}) at h {h}: z {}",
                        p.z
                    );
                    let (pu, pv) = project(&cfg, &pose, &p).unwrap();
                    assert!((pu - u).abs() < 1e-7 && (pv - v).abs() < 1e-7);
                }
            }
            // 83° below the horizon, the whole image sees the ground
            assert_eq!(valid, cfg.width * cfg.height);
        }
    }

    #[test]
    fn the_principal_point_sees_h_over_the_cosine_of_the_axis_to_the_normal() {
        let (cfg, pose) = level(1.3);
        let axis = pose.r_wc.column(2).into_owned();
        let to_normal = axis.angle(&Vector3::new(0.0, 0.0, -1.0));
        assert!(
            (to_normal.to_degrees() - 7.0).abs() < 1e-9,
            "{}",
            to_normal.to_degrees()
        );
        let d = depth::at_pixel(&cfg, &pose, 1.3, cfg.cx, cfg.cy).unwrap();
        assert!((d - 1.3 / to_normal.cos()).abs() < 1e-12, "{d}");
        // and not the paper's notation's h / cos 83°
        assert!((d - 1.3 / 83f64.to_radians().cos()).abs() > 5.0);
    }

    #[test]
    fn rays_at_or_above_the_horizon_are_invalid() {
        let cfg = CameraConfig {
            angle_deg: -10.0,
            ..CameraConfig::default()
        };
        let pose = CameraPose::of_vehicle(&cfg, Vector3::new(0.0, 0.0, 1.0));
        let n = (cfg.width * cfg.height) as usize;
        let (mut f, mut q) = (vec![0f32; n], vec![0u16; n]);
        depth::fill_f32(&cfg, &pose, 1.0, &mut f);
        depth::fill_u16(&cfg, &pose, 1.0, &mut q);
        let (mut above, mut below) = (0, 0);
        for v in 0..cfg.height as usize {
            for u in 0..cfg.width as usize {
                let k = v * cfg.width as usize + u;
                let up = (pose.r_wc * ray(&cfg, u as f64, v as f64)).z >= 0.0;
                if up {
                    above += 1;
                    assert!(f[k].is_nan() && q[k] == 0, "({u}, {v}) looks up");
                } else {
                    below += 1;
                    assert!(f[k] > 0.0, "({u}, {v}) looks down");
                    // u16 at 5000 per metre ends at 13.1 m
                    let far = f[k] as f64 * DEPTH_SCALE >= 65535.5;
                    assert_eq!(q[k] == 0, far, "({u}, {v}) at {} m", f[k]);
                }
            }
        }
        assert!(above > 0 && below > 0, "the horizon crosses the image");
    }

    #[test]
    fn on_random_poses_eq12_agrees_with_a_ray_plane_intersection() {
        let mut r = Draw(7);
        let cfg = CameraConfig::default();
        for _ in 0..200 {
            let (roll, pitch, yaw) = (r.range(-0.4, 0.4), r.range(-0.4, 0.4), r.range(-3.1, 3.1));
            let body = Vector3::new(r.range(-5.0, 5.0), r.range(-5.0, 5.0), r.range(0.2, 6.0));
            let r_wb: Matrix3<f64> = Rotation3::from_euler_angles(roll, pitch, yaw).into_inner();
            let pose = CameraPose::of_body(&cfg, body, &r_wb);
            if pose.height() <= 0.0 {
                continue;
            }
            // the same camera as an isometry, built apart from CameraPose
            let cam = Isometry3::from_parts(
                Translation3::from(body + r_wb * Vector3::from(cfg.mount_m)),
                nalgebra::UnitQuaternion::from_matrix(&(r_wb * cfg.r_body_camera())),
            );
            let ground_n = Unit::new_normalize(Vector3::z());
            for _ in 0..20 {
                let (u, v) = (r.range(0.0, 639.0), r.range(0.0, 479.0));
                let dir =
                    cam.rotation * Vector3::new((u - cfg.cx) / cfg.fx, (v - cfg.cy) / cfg.fy, 1.0);
                let o = Point3::from(cam.translation.vector);
                let denom = ground_n.dot(&dir);
                let eq12 = depth::at_pixel(&cfg, &pose, pose.height(), u, v);
                if denom >= 0.0 {
                    assert!(eq12.is_none());
                    continue;
                }
                let t = -ground_n.dot(&o.coords) / denom;
                let hit = o + dir * t;
                let axis = cam.rotation * Vector3::z();
                let z_depth = (hit - o).dot(&axis);
                let d = eq12.expect("the ray meets the ground");
                assert!((d - z_depth).abs() <= 1e-9 * z_depth, "{d} vs {z_depth}");
            }
        }
    }

    #[test]
    fn frames_are_seeded_textured_and_a_flat_ground_is_uniform() {
        let (cfg, pose) = level(1.0);
        let n = (cfg.width * cfg.height) as usize;
        let tex = TextureConfig::default();
        let (mut a, mut b, mut c) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
        render::render(&cfg, &pose, &tex, &mut a);
        render::render(&cfg, &pose, &tex, &mut b);
        assert_eq!(a, b, "the same seed renders the same frame");
        let other = TextureConfig {
            seed: 2,
            ..tex.clone()
        };
        render::render(&cfg, &pose, &other, &mut c);
        assert_ne!(a, c);
        // corners: pixels with a strong gradient in both directions
        let w = cfg.width as usize;
        let at = |x: usize, y: usize| a[y * w + x] as i32;
        let mut corners = 0;
        for y in 1..cfg.height as usize - 1 {
            for x in 1..w - 1 {
                let gx = at(x + 1, y) - at(x - 1, y);
                let gy = at(x, y + 1) - at(x, y - 1);
                if gx.abs() > 20 && gy.abs() > 20 {
                    corners += 1;
                }
            }
        }
        assert!(corners > 500, "{corners} corner pixels");
        let flat = TextureConfig {
            kind: TextureKind::Flat,
            ..tex
        };
        render::render(&cfg, &pose, &flat, &mut c);
        assert!(c
            .iter()
            .all(|&g| g == (render::FLAT_GRAY * 255.0).round() as u8));
    }
}
