//! Rendering meshes: shaded images and traversal-cost heatmaps, written as PNG.

use super::camera::Camera;
use crate::geometry::{Hit, Ray, Vec3};
use crate::kdtree::KdTree;
use crate::query::Intersector;
use anyhow::{Context, Result};
use rayon::prelude::*;
use std::path::Path;

/// How hit points are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shade {
    /// The surface normal mapped to RGB.
    Normal,
    /// Lambertian light from over the camera's shoulder, with a shadow ray (any-hit).
    Diffuse,
    /// Ambient occlusion with this many any-hit rays per pixel.
    Ao(u32),
}

impl std::str::FromStr for Shade {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "normal" => Ok(Shade::Normal),
            "diffuse" => Ok(Shade::Diffuse),
            "ao" => Ok(Shade::Ao(16)),
            _ => match s.strip_prefix("ao:").map(str::parse::<u32>) {
                Some(Ok(n)) if n > 0 => Ok(Shade::Ao(n)),
                _ => Err(format!("unknown shading '{s}' (expected normal, diffuse, ao or ao:N)")),
            },
        }
    }
}

/// What a heatmap counts per pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Heatmap {
    /// Visited tree nodes.
    Nodes,
    /// Ray/triangle tests.
    Triangles,
}

impl std::str::FromStr for Heatmap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "nodes" => Ok(Heatmap::Nodes),
            "triangles" => Ok(Heatmap::Triangles),
            _ => Err(format!("unknown heatmap '{s}' (expected nodes or triangles)")),
        }
    }
}

/// An 8-bit RGB image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// Writes the image as PNG.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
        let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().with_context(|| format!("{}", path.display()))?;
        writer.write_image_data(&self.rgb).with_context(|| format!("{}: cannot write", path.display()))
    }
}

/// Image size and viewpoint.
#[derive(Clone, Copy, Debug)]
pub struct View {
    /// The camera.
    pub camera: Camera,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

const BACKGROUND: [u8; 3] = [30, 30, 38];

/// Renders the view with `engine`; `on_row` is called once per finished row (for progress).
pub fn render(engine: &dyn Intersector, view: &View, shade: Shade, on_row: &(dyn Fn() + Sync)) -> Image {
    // Secondary rays are lifted off surfaces by a fraction of this distance.
    let scale = view.target_distance().max(f32::MIN_POSITIVE);
    let rgb = rows(view, on_row, |ray| {
        let Some(hit) = engine.closest_hit(ray) else {
            return BACKGROUND;
        };
        shade_hit(engine, ray, &hit, shade, scale)
    });
    Image { width: view.width, height: view.height, rgb }
}

/// A false-colour image of the per-pixel traversal cost, and the largest count (the top of the
/// colour scale, whose bottom is 0). A legend strip runs along the bottom rows.
pub fn heatmap(tree: &KdTree, view: &View, kind: Heatmap, on_row: &(dyn Fn() + Sync)) -> (Image, u64) {
    let w = view.width as usize;
    let counts: Vec<u64> = (0..view.height as usize * w)
        .into_par_iter()
        .map(|i| {
            let ray = view.camera.pixel_ray((i % w) as u32, (i / w) as u32, view.width, view.height);
            let (_, stats) = tree.intersect_with_stats(&ray);
            if (i + 1) % w == 0 {
                on_row();
            }
            match kind {
                Heatmap::Nodes => stats.traversed_nodes.len() as u64,
                Heatmap::Triangles => stats.tested_triangles,
            }
        })
        .collect();
    let max = counts.iter().copied().max().unwrap_or(0).max(1);
    let mut rgb: Vec<u8> = counts.iter().flat_map(|&c| colour_scale(c as f32 / max as f32)).collect();
    let legend_rows = (view.height as usize / 40).clamp(1, 16).min(view.height as usize);
    for y in view.height as usize - legend_rows..view.height as usize {
        for x in 0..w {
            let c = colour_scale(x as f32 / (w.max(2) - 1) as f32);
            rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
        }
    }
    (Image { width: view.width, height: view.height, rgb }, max)
}

/// The "inferno"-like scale from black through purple and orange to pale yellow, for `x` in 0..1.
pub fn colour_scale(x: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[0.0, 0.0, 0.02], [0.34, 0.06, 0.43], [0.73, 0.21, 0.33], [0.98, 0.55, 0.04], [0.99, 1.0, 0.64]];
    let x = x.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = ((STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f) * 255.0).round() as u8;
    }
    out
}

fn rows(view: &View, on_row: &(dyn Fn() + Sync), pixel: impl Fn(&Ray) -> [u8; 3] + Sync) -> Vec<u8> {
    let w = view.width as usize;
    let mut rgb = vec![0u8; w * view.height as usize * 3];
    rgb.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let ray = view.camera.pixel_ray(x as u32, y as u32, view.width, view.height);
            row[x * 3..x * 3 + 3].copy_from_slice(&pixel(&ray));
        }
        on_row();
    });
    rgb
}

impl View {
    fn target_distance(&self) -> f32 {
        (self.camera.target - self.camera.eye).length()
    }
}

fn shade_hit(engine: &dyn Intersector, ray: &Ray, hit: &Hit, shade: Shade, scale: f32) -> [u8; 3] {
    let Some(tri) = engine.triangle(hit.triangle) else {
        return BACKGROUND;
    };
    let mut n = tri.normal();
    if n.dot(ray.direction) > 0.0 {
        n = -n;
    }
    let p = ray.at(hit.t) + n * (scale * 1e-5);
    let value = match shade {
        Shade::Normal => return to_rgb(n * 0.5 + Vec3::splat(0.5)),
        Shade::Diffuse => {
            let light = (-ray.direction.normalize() + Vec3::new(0.4, 0.8, 0.2)).normalize();
            let lit = n.dot(light).max(0.0);
            let shadowed = lit > 0.0 && engine.any_hit(&Ray::new(p, light));
            0.12 + 0.88 * if shadowed { 0.0 } else { lit }
        }
        Shade::Ao(samples) => {
            let (t, b) = n.any_orthonormal_pair();
            let open = (0..samples)
                .filter(|&i| {
                    // A fixed per-pixel pattern (no randomness) keeps renders reproducible.
                    let (u, v) = (halton(i + 1, 2), halton(i + 1, 3));
                    let r = u.sqrt();
                    let phi = std::f32::consts::TAU * v;
                    let d = t * (r * phi.cos()) + b * (r * phi.sin()) + n * (1.0 - u).max(0.0).sqrt();
                    !engine.any_hit(&Ray::new(p, d).with_range(0.0, scale * 0.3))
                })
                .count();
            open as f32 / samples as f32
        }
    };
    to_rgb(Vec3::new(0.9, 0.85, 0.75) * value)
}

fn halton(mut i: u32, base: u32) -> f32 {
    let (mut f, mut r) = (1.0f32, 0.0f32);
    while i > 0 {
        f /= base as f32;
        r += f * (i % base) as f32;
        i /= base;
    }
    r
}

fn to_rgb(c: Vec3) -> [u8; 3] {
    let c = c.clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
    [c.x.round() as u8, c.y.round() as u8, c.z.round() as u8]
}
