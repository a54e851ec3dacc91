//! The ego camera's drive: forward at constant speed with mild yaw, pitch and lateral sway.

use glam::{DMat3, DVec3};

/// A rigid camera-to-frame transform `X_frame = R X_cam + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation (columns are the camera axes in the outer frame).
    pub r: DMat3,
    /// Camera centre in the outer frame.
    pub t: DVec3,
}

impl Pose {
    /// The identity.
    pub const IDENTITY: Pose = Pose {
        r: DMat3::IDENTITY,
        t: DVec3::ZERO,
    };

    /// `self * other` (apply `other` first).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.r * p + self.t
    }

    /// The row-major 3x4 matrix `[R | t]`.
    pub fn to_3x4(&self) -> [f64; 12] {
        let mut m = [0.0; 12];
        for i in 0..3 {
            let row = self.r.row(i);
            m[i * 4] = row.x;
            m[i * 4 + 1] = row.y;
            m[i * 4 + 2] = row.z;
            m[i * 4 + 3] = self.t[i];
        }
        m
    }

    /// From a row-major 3x4 matrix.
    pub fn from_3x4(m: &[f64; 12]) -> Pose {
        let r = DMat3::from_cols(
            DVec3::new(m[0], m[4], m[8]),
            DVec3::new(m[1], m[5], m[9]),
            DVec3::new(m[2], m[6], m[10]),
        );
        Pose {
            r,
            t: DVec3::new(m[3], m[7], m[11]),
        }
    }
}

/// Rotation about y by `a` (yaw; positive turns the forward axis towards +x).
pub fn rot_y(a: f64) -> DMat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    DMat3::from_cols(DVec3::new(c, 0.0, -s), DVec3::Y, DVec3::new(s, 0.0, c))
}

/// Rotation about x by `a` (pitch; positive turns the forward axis up, towards -y).
pub fn rot_x(a: f64) -> DMat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    DMat3::from_cols(DVec3::X, DVec3::new(0.0, c, s), DVec3::new(0.0, -s, c))
}

/// Rotation about z by `a` (roll).
pub fn rot_z(a: f64) -> DMat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    DMat3::from_cols(DVec3::new(c, s, 0.0), DVec3::new(-s, c, 0.0), DVec3::Z)
}

/// Parameters of the ego drive.
#[derive(Clone, Copy, Debug)]
pub struct Trajectory {
    /// Forward speed, metres per frame.
    pub speed: f64,
    /// Yaw oscillation amplitude (rad), period (frames) and phase.
    pub yaw: (f64, f64, f64),
    /// Pitch oscillation (rad, frames, phase).
    pub pitch: (f64, f64, f64),
    /// Roll oscillation (rad, frames, phase).
    pub roll: (f64, f64, f64),
    /// Lateral sway (m, frames, phase).
    pub sway: (f64, f64, f64),
    /// Vertical bounce (m, frames, phase).
    pub bounce: (f64, f64, f64),
}

fn wave(p: (f64, f64, f64), f: f64) -> f64 {
    p.0 * libm::sin(std::f64::consts::TAU * f / p.1 + p.2)
}

impl Trajectory {
    /// A random mild drive at `speed` metres per frame.
    pub fn random(rng: &mut crate::rng::Rng, speed: f64) -> Self {
        // Phases are drawn from [0, 6.28) (not TAU): the data sets already written depend on it.
        #[allow(clippy::approx_constant)]
        const PHASES: f64 = 6.28;
        let mut osc =
            |amp: f64, lo: f64, hi: f64| (amp * rng.range(0.5, 1.0), rng.range(lo, hi), rng.range(0.0, PHASES));
        Trajectory {
            speed,
            yaw: osc(0.035, 25.0, 60.0),
            pitch: osc(0.012, 8.0, 20.0),
            roll: osc(0.006, 10.0, 30.0),
            sway: osc(0.35, 30.0, 70.0),
            bounce: osc(0.02, 6.0, 14.0),
        }
    }

    /// A straight drive with no oscillation.
    pub fn straight(speed: f64) -> Self {
        let none = (0.0, 1.0, 0.0);
        Trajectory {
            speed,
            yaw: none,
            pitch: none,
            roll: none,
            sway: none,
            bounce: none,
        }
    }

    /// Camera-to-street transform of frame `f`.
    pub fn street_pose(&self, f: usize) -> Pose {
        let x = f as f64;
        let r = rot_y(wave(self.yaw, x)) * rot_x(wave(self.pitch, x)) * rot_z(wave(self.roll, x));
        let t = DVec3::new(wave(self.sway, x), wave(self.bounce, x), x * self.speed);
        Pose { r, t }
    }

    /// `T_wc` of frame `f`: camera-to-world with the world frame being frame 0's camera.
    pub fn t_wc(&self, f: usize) -> Pose {
        self.street_pose(0).inverse().compose(&self.street_pose(f))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_pose_is_identity_and_motion_is_forward() {
        let mut rng = crate::rng::Rng::new(3);
        let tr = Trajectory::random(&mut rng, 1.0);
        let p0 = tr.t_wc(0);
        assert!((p0.r - DMat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|v| *v < 1e-12));
        assert!(p0.t.length() < 1e-12);
        let p10 = tr.t_wc(10);
        assert!((p10.t.z - 10.0).abs() < 0.5, "{:?}", p10.t);
        let back = Pose::from_3x4(&p10.to_3x4());
        assert_eq!(back, p10);
        let id = p10.compose(&p10.inverse());
        assert!(id.t.length() < 1e-12);
    }
}
