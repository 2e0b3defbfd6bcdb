//! Rendering meshes: shaded images and traversal-cost heatmaps, written as PNG.

use super::camera::Camera;
use crate::geometry::{Hit, Ray, Vec3};
use crate::kdtree::KdTree;
use crate::query::Intersector;
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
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
    /// Sets the pixels of a rectangle (clipped to the image) to `colour(x)`.
    fn fill(&mut self, x: u32, y: u32, w: u32, h: u32, colour: impl Fn(u32) -> [u8; 3]) {
        for py in y..(y + h).min(self.height) {
            for px in x..(x + w).min(self.width) {
                let at = (py as usize * self.width as usize + px as usize) * 3;
                self.rgb[at..at + 3].copy_from_slice(&colour(px));
            }
        }
    }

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
    let w = view.width as usize;
    let mut rgb = vec![0u8; w * view.height as usize * 3];
    rgb.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        // A row's primary rays at once, so that the tree can trace neighbours as packets.
        let rays: Vec<Ray> =
            (0..w).map(|x| view.camera.pixel_ray(x as u32, y as u32, view.width, view.height)).collect();
        let mut hits = vec![None; w];
        engine.closest_hits(&rays, &mut hits);
        for (x, (ray, hit)) in rays.iter().zip(&hits).enumerate() {
            let colour = hit.map_or(BACKGROUND, |h| shade_hit(engine, ray, &h, shade, scale, (y * w + x) as u64));
            row[x * 3..x * 3 + 3].copy_from_slice(&colour);
        }
        on_row();
    });
    Image { width: view.width, height: view.height, rgb }
}

/// The colour scale of a heatmap: black for 0 up to pale yellow for `top`, and pale yellow for
/// every count above `top` too.
///
/// The top is not the largest count: a few rays grazing the silhouette visit far more nodes than
/// the rest and would leave everything else dark. It is the [`HeatScale::PERCENTILE`]th
/// percentile of the non-zero counts (pixels whose ray visits nothing, outside the tree's box,
/// do not dilute it).
///
/// ```
/// use kdray::tools::render::HeatScale;
/// let mut counts = vec![0; 50];
/// counts.extend(1..=1000);
/// let scale = HeatScale::of(&counts);
/// assert_eq!((scale.top, scale.max), (990, 1000));
/// assert_eq!(scale.colour(2000), scale.colour(990));
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeatScale {
    /// The count drawn pale yellow, and the count above which colours are clamped (at least 1).
    pub top: u64,
    /// The largest count of any pixel.
    pub max: u64,
}

impl HeatScale {
    /// The percentile of the non-zero counts that becomes the top of the scale.
    pub const PERCENTILE: u64 = 99;

    /// The scale for these per-pixel counts.
    pub fn of(counts: &[u64]) -> HeatScale {
        let max = counts.iter().copied().max().unwrap_or(0);
        let mut nonzero: Vec<u64> = counts.iter().copied().filter(|&c| c > 0).collect();
        if nonzero.is_empty() {
            return HeatScale { top: 1, max };
        }
        // Nearest rank: the smallest count with at least PERCENTILE % of the counts at or below it.
        let rank = (nonzero.len() as u64 * Self::PERCENTILE).div_ceil(100).max(1) as usize;
        let (_, &mut top, _) = nonzero.select_nth_unstable(rank - 1);
        HeatScale { top: top.max(1), max }
    }

    /// The colour of a pixel with this count.
    pub fn colour(&self, count: u64) -> [u8; 3] {
        colour_scale(count.min(self.top) as f32 / self.top as f32)
    }
}

/// The traversal cost of the primary ray of every pixel, row by row: visited tree nodes or
/// ray/triangle tests. `on_row` is called once per finished row (for progress).
pub fn heatmap_counts(tree: &KdTree, view: &View, kind: Heatmap, on_row: &(dyn Fn() + Sync)) -> Vec<u64> {
    let w = view.width as usize;
    let mut counts = vec![0u64; w * view.height as usize];
    counts.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, count) in row.iter_mut().enumerate() {
            let ray = view.camera.pixel_ray(x as u32, y as u32, view.width, view.height);
            let (_, stats) = tree.intersect_with_stats(&ray);
            *count = match kind {
                Heatmap::Nodes => stats.traversed_nodes.len() as u64,
                Heatmap::Triangles => stats.tested_triangles,
            };
        }
        on_row();
    });
    counts
}

/// A false-colour picture of the per-pixel traversal cost ([`heatmap_counts`]) on the colour
/// scale [`HeatScale::of`] the counts, with a legend along the bottom: the colour bar with
/// labelled ticks (the last one reads `top+` when larger counts were clamped) and a caption in
/// the top-left corner saying what is counted and the largest count. Images too small for
/// legible labels (under 120 x 80 pixels) get the colour bar alone.
pub fn heatmap(tree: &KdTree, view: &View, kind: Heatmap, on_row: &(dyn Fn() + Sync)) -> (Image, HeatScale) {
    let counts = heatmap_counts(tree, view, kind, on_row);
    let scale = HeatScale::of(&counts);
    (heatmap_image(&counts, view.width, view.height, kind, &scale), scale)
}

/// Colours row-major `counts` of a `width` x `height` image on `scale` and draws the legend (see
/// [`heatmap`]).
///
/// # Panics
///
/// When `counts` does not hold `width * height` values.
pub fn heatmap_image(counts: &[u64], width: u32, height: u32, kind: Heatmap, scale: &HeatScale) -> Image {
    assert_eq!(counts.len(), width as usize * height as usize, "one count per pixel");
    let rgb = counts.iter().flat_map(|&c| scale.colour(c)).collect();
    let mut image = Image { width, height, rgb };
    if width >= 120 && height >= 80 {
        draw_legend(&mut image, kind, scale);
    } else if width > 0 && height > 0 {
        let rows = (height / 40).clamp(1, 16);
        let bar_end = width.saturating_sub(1).max(1);
        image.fill(0, height - rows, width, rows, |x| colour_scale(x as f32 / bar_end as f32));
    }
    image
}

impl Heatmap {
    /// What is counted, as the legend and the command line say it.
    pub fn caption(self) -> &'static str {
        match self {
            Heatmap::Nodes => "visited nodes per pixel",
            Heatmap::Triangles => "triangle tests per pixel",
        }
    }
}

const LEGEND_BACKDROP: [u8; 3] = [18, 18, 24];
const LEGEND_INK: [u8; 3] = [230, 230, 230];

fn draw_legend(image: &mut Image, kind: Heatmap, scale: &HeatScale) {
    use super::font::{self, draw_text, text_width};
    let (w, h) = (image.width, image.height);
    // Font pixels grow with the picture: 1 up to 600 pixels, 2 up to 1000, ...
    let s = ((w.min(h * 4 / 3) + 200) / 400).clamp(1, 4);
    let text_h = font::HEIGHT * s;

    // Caption, top left.
    let caption = format!("{} (max {})", kind.caption(), scale.max);
    let caption = if text_width(&caption, s) + 6 * s <= w { caption } else { kind.caption().to_string() };
    if text_width(&caption, s) + 6 * s <= w {
        image.fill(0, 0, text_width(&caption, s) + 6 * s, text_h + 6 * s, |_| LEGEND_BACKDROP);
        draw_text(image, (3 * s) as i64, (3 * s) as i64, s, &caption, LEGEND_INK);
    }

    // Colour bar with ticks and labels, in a band along the bottom.
    let (bar_h, tick_h) = (6 * s, 2 * s);
    let band_h = 3 * s + bar_h + tick_h + s + text_h + 3 * s;
    let band_top = h - band_h;
    image.fill(0, band_top, w, band_h, |_| LEGEND_BACKDROP);
    let (x0, x1) = (6 * s, w - 6 * s - 1);
    let bar_top = band_top + 3 * s;
    let span = (x1 - x0) as f32;
    image.fill(x0, bar_top, x1 - x0 + 1, bar_h, |x| colour_scale((x - x0) as f32 / span));

    let top_label = if scale.max > scale.top { format!("{}+", scale.top) } else { scale.top.to_string() };
    let step = nice_step(scale.top as f64 / 5.0).max(1);
    let tick_x = |v: u64| x0 + ((v as f64 / scale.top as f64) * span as f64).round() as u32;
    let top_left = (x1 + 1).saturating_sub(text_width(&top_label, s)).min(tick_x(scale.top));
    let mut ticks = vec![(0u64, "0".to_string())];
    let mut v = step;
    while v < scale.top {
        let label = v.to_string();
        let half = text_width(&label, s) / 2;
        let last_right = ticks.last().map(|(t, l)| tick_x(*t) + text_width(l, s) / 2).unwrap_or(0);
        if tick_x(v) >= last_right + half + 4 * s && tick_x(v) + half + 4 * s <= top_left {
            ticks.push((v, label));
        }
        v += step;
    }
    let label_top = bar_top + bar_h + tick_h + s;
    for (v, label) in &ticks {
        let x = tick_x(*v);
        image.fill(x.min(x1 + 1 - s), bar_top + bar_h, s, tick_h, |_| LEGEND_INK);
        let left = x.saturating_sub(text_width(label, s) / 2);
        draw_text(image, left as i64, label_top as i64, s, label, LEGEND_INK);
    }
    image.fill(x1 + 1 - s, bar_top + bar_h, s, tick_h, |_| LEGEND_INK);
    draw_text(image, top_left as i64, label_top as i64, s, &top_label, LEGEND_INK);
}

/// The round number (1, 2 or 5 times a power of ten) nearest above `raw`.
fn nice_step(raw: f64) -> u64 {
    let mut p = 1u64;
    loop {
        for m in [1, 2, 5] {
            if (m * p) as f64 >= raw {
                return m * p;
            }
        }
        p *= 10;
    }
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

impl View {
    fn target_distance(&self) -> f32 {
        (self.camera.target - self.camera.eye).length()
    }
}

fn shade_hit(engine: &dyn Intersector, ray: &Ray, hit: &Hit, shade: Shade, scale: f32, pixel: u64) -> [u8; 3] {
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
            // One Halton pattern for all pixels, shifted by a per-pixel offset seeded with the
            // pixel's index: reproducible (and the same for every engine), and noise instead of
            // the contour bands a pattern shared unshifted would draw.
            let mut rng = Pcg64Mcg::seed_from_u64(pixel);
            let (du, dv): (f32, f32) = (rng.r#gen(), rng.r#gen());
            let open = (0..samples)
                .filter(|&i| {
                    let (u, v) = ((halton(i + 1, 2) + du).fract(), (halton(i + 1, 3) + dv).fract());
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_ignores_empty_pixels_and_clamps_outliers() {
        let mut counts = vec![0u64; 10_000];
        counts.extend(std::iter::repeat_n(10, 990));
        counts.extend(std::iter::repeat_n(500, 10));
        let scale = HeatScale::of(&counts);
        assert_eq!(scale, HeatScale { top: 10, max: 500 });
        assert_eq!(scale.colour(0), colour_scale(0.0));
        assert_eq!(scale.colour(10), colour_scale(1.0));
        assert_eq!(scale.colour(500), colour_scale(1.0));
        assert_eq!(HeatScale::of(&[]), HeatScale { top: 1, max: 0 });
        assert_eq!(HeatScale::of(&[0, 0]), HeatScale { top: 1, max: 0 });
        assert_eq!(HeatScale::of(&[0, 7]), HeatScale { top: 7, max: 7 });
    }

    #[test]
    fn nice_steps_are_one_two_or_five_times_a_power_of_ten() {
        let steps: Vec<u64> = [0.3, 1.0, 1.5, 3.0, 7.0, 23.4, 60.0].iter().map(|&r| nice_step(r)).collect();
        assert_eq!(steps, [1, 1, 2, 5, 10, 50, 100]);
    }

    /// Distinct colours in the rows `rows` of an image.
    fn colours(image: &Image, rows: std::ops::Range<u32>) -> std::collections::BTreeSet<[u8; 3]> {
        let w = image.width as usize;
        rows.flat_map(|y| (0..w).map(move |x| (y as usize * w + x) * 3))
            .map(|at| [image.rgb[at], image.rgb[at + 1], image.rgb[at + 2]])
            .collect()
    }

    #[test]
    fn legends_have_a_colour_bar_and_labels() {
        let (w, h) = (400u32, 300u32);
        let counts: Vec<u64> = (0..w * h).map(|i| (i % w) as u64 / 4).collect();
        let scale = HeatScale::of(&counts);
        let image = heatmap_image(&counts, w, h, Heatmap::Nodes, &scale);
        assert_eq!(image.rgb.len(), (w * h * 3) as usize);
        // The band along the bottom holds the backdrop, the labels' ink and the whole scale.
        let band = colours(&image, h - 30..h);
        assert!(band.contains(&LEGEND_BACKDROP) && band.contains(&LEGEND_INK));
        assert!(band.contains(&colour_scale(0.0)) && band.contains(&colour_scale(1.0)));
        assert!(band.len() > 100, "{} colours", band.len());
        // The caption in the top-left corner.
        assert!(colours(&image, 0..12).contains(&LEGEND_INK));
        // Above the band, only heatmap colours.
        let middle = colours(&image, 40..h - 40);
        assert!(middle.iter().all(|c| (0..=scale.top).any(|v| scale.colour(v) == *c)));
    }

    #[test]
    fn small_heatmaps_get_the_colour_bar_alone() {
        let (w, h) = (50u32, 30u32);
        let counts = vec![3u64; (w * h) as usize];
        let image = heatmap_image(&counts, w, h, Heatmap::Triangles, &HeatScale::of(&counts));
        assert_eq!(colours(&image, 0..h - 1), [colour_scale(1.0)].into());
        let bar = colours(&image, h - 1..h);
        assert!(bar.contains(&colour_scale(0.0)) && bar.contains(&colour_scale(1.0)) && !bar.contains(&LEGEND_INK));
        let one = heatmap_image(&[0], 1, 1, Heatmap::Nodes, &HeatScale::of(&[0]));
        assert_eq!(one.rgb.len(), 3);
    }
}
