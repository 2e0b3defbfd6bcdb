//! The packet path on a real mesh: every answer equals the single-ray path bit for bit, and
//! brute force on a sample; camera rays really travel as packets.

use kdray::brute::BruteForce;
use kdray::geometry::{Ray, Vec3};
use kdray::kdtree::{BuildConfig, KdTree, PACKET_SIZE, is_coherent};
use kdray::mesh::Mesh;
use kdray::query::Intersector;
use kdray::tools::rays::{RayKind, generate};

fn bunny() -> (Mesh, KdTree) {
    let mesh = Mesh::load(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/bunny.ply")).unwrap();
    let tree = KdTree::build(&mesh, &BuildConfig::default());
    (mesh, tree)
}

#[test]
fn packets_equal_single_rays_and_brute_force_on_the_bunny() {
    let (mesh, tree) = bunny();
    let oracle = BruteForce::new(&mesh);
    for kind in [RayKind::Camera, RayKind::Random, RayKind::Diffuse] {
        // Enough rays (256Ki and one) for the batch queries to time both ways of tracing
        // scattered rays.
        let rays = generate(kind, &tree, &mesh.bounds(), 262_145, 3).unwrap();
        let single: Vec<_> = rays.iter().map(|r| tree.intersect(r)).collect();
        let occluded: Vec<_> = rays.iter().map(|r| tree.occluded(r)).collect();
        assert!(tree.intersect_all(&rays) == single, "{kind}: packet closest hits differ from single-ray ones");
        assert!(tree.occluded_all(&rays) == occluded, "{kind}: packet any-hit answers differ from single-ray ones");
        let first: Vec<_> = rays.iter().map(|r| tree.first_hit(r)).collect();
        assert!(tree.first_hit_all(&rays) == first, "{kind}: packet first hits differ from single-ray ones");
        for i in (0..rays.len()).step_by(200) {
            assert_eq!(single[i], oracle.intersect(&rays[i]), "{kind} ray {i} differs from brute force");
        }
    }
}

/// Rays of a lens camera (origins spread over an aperture, aimed at a focal plane) are alike
/// without being packet-coherent; the batch answers still equal the single-ray ones.
#[test]
fn lens_camera_rays_equal_single_rays() {
    let (mesh, tree) = bunny();
    let pinhole = generate(RayKind::Camera, &tree, &mesh.bounds(), 40_000, 1).unwrap();
    let aperture = 0.02 * mesh.bounds().extent().max_element();
    let rays: Vec<Ray> = pinhole
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (u, v) = (((i * 7919) % 101) as f32 / 50.0 - 1.0, ((i * 104_729) % 97) as f32 / 48.0 - 1.0);
            let origin = r.origin + Vec3::new(u, v, 0.0) * aperture;
            Ray::new(origin, r.at(1.0) - origin)
        })
        .collect();
    let coherent = rays.chunks_exact(PACKET_SIZE).filter(|g| is_coherent((*g).try_into().unwrap(), 1.0)).count();
    assert!(coherent * 10 < rays.len() / PACKET_SIZE, "{coherent} lens groups are packet-coherent");
    let single: Vec<_> = rays.iter().map(|r| tree.intersect(r)).collect();
    assert!(tree.intersect_all(&rays) == single);
    let first: Vec<_> = rays.iter().map(|r| tree.first_hit(r)).collect();
    assert!(tree.first_hit_all(&rays) == first);
}

#[test]
fn camera_rays_travel_as_packets() {
    let (mesh, tree) = bunny();
    let rays = generate(RayKind::Camera, &tree, &mesh.bounds(), 40_000, 1).unwrap();
    let groups: Vec<&[_; PACKET_SIZE]> = rays.chunks_exact(PACKET_SIZE).map(|g| g.try_into().unwrap()).collect();
    let coherent = groups.iter().filter(|g| is_coherent(g, tree.root_box().max_abs_coordinate())).count();
    assert!(coherent * 100 >= groups.len() * 95, "{coherent} of {} camera packets coherent", groups.len());
    let random = generate(RayKind::Random, &tree, &mesh.bounds(), 4_000, 1).unwrap();
    let random_coherent =
        random.chunks_exact(PACKET_SIZE).filter(|g| is_coherent((*g).try_into().unwrap(), 1.0)).count();
    assert_eq!(random_coherent, 0, "random rays should be traced one by one");
}
