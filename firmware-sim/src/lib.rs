//! ctadepth-sim: the simulated vehicle's camera.
//!
//! A deterministic procedural street scene (road with markings, sidewalks and kerbs, building
//! facades, poles, trees, parked and moving cars, sky) rendered by ray casting from an ego camera
//! that drives down the street, KITTI-like. Each frame gives RGB, metric depth, a dynamic-object
//! mask, the camera pose and the intrinsics; [`dataset`] writes them in the layout of
//! `docs/dataset.md`.
//!
//! Modules: [`rng`] (SplitMix64), [`texture`] (procedural textures), [`scene`] (scene content;
//! the private `scene_gen` generates it: [`Scene::generate`](scene::Scene::generate)),
//! [`traffic`] (parked and moving cars), [`trajectory`] (the ego drive), [`ray`] (ray casting:
//! hits, car states, intersections), [`render`] (the camera and the frame loop), [`shade`]
//! (materials and lighting), [`dataset`] (the on-disk layout), [`colormap`] (the depth images'
//! colour map), [`ecu`] (a host simulation of the ECU firmware running the runtime on the
//! camera's frames).

pub mod colormap;
pub mod dataset;
pub mod ecu;
pub mod ray;
pub mod render;
pub mod rng;
pub mod scene;
mod scene_gen;
pub mod shade;
pub mod texture;
pub mod traffic;
pub mod trajectory;

/// Frame rate of every sequence (Hz), as KITTI.
pub const FRAME_RATE: f64 = 10.0;

use render::{Camera, Frame, RenderOptions};
use rng::Rng;
use scene::Scene;
use trajectory::{Pose, Trajectory};

/// One simulated drive: a scene and the ego trajectory through it.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// The scene.
    pub scene: Scene,
    /// The ego drive.
    pub trajectory: Trajectory,
    /// Number of frames.
    pub frames: usize,
}

impl Sequence {
    /// Sequence number `index` of the data set seeded with `seed` (each sequence has its own
    /// random stream, so sequences do not depend on each other or on the sequence count).
    pub fn new(seed: u64, index: u64, frames: usize, speed: f64) -> Self {
        let mut rng = Rng::stream(seed, index);
        let trajectory = Trajectory::random(&mut rng, speed);
        let scene = Scene::generate(&mut rng, frames, speed);
        Sequence {
            scene,
            trajectory,
            frames,
        }
    }

    /// Camera-to-world pose `T_wc` of frame `f` (world = the first camera).
    pub fn t_wc(&self, f: usize) -> Pose {
        self.trajectory.t_wc(f)
    }

    /// Renders frame `f`.
    pub fn render(&self, cam: &Camera, f: usize, opts: &RenderOptions) -> Frame {
        render::render(
            &self.scene,
            cam,
            &self.trajectory.street_pose(f),
            f as f64 / FRAME_RATE,
            opts,
        )
    }
}
