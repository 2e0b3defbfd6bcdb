//! Mesh loading: OBJ, PLY (ASCII and binary of both byte orders) and `.cs350_binary`, their
//! error messages, robustness against arbitrary bytes, the bundled assets and (ignored by
//! default) the real meshes in `../shared/models`.

use kdray::geometry::Vec3;
use kdray::mesh::{Mesh, MeshError, MeshFormat};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn manifest_path(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

fn obj(text: &str) -> Result<Mesh, MeshError> {
    Mesh::from_obj_bytes(text.as_bytes(), "test.obj")
}

fn v(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

/// Asserts that `result` failed with a message naming `file` and containing `problem`.
#[track_caller]
fn assert_error(result: Result<Mesh, MeshError>, file: &str, problem: &str) {
    let message = result.expect_err("expected an error").to_string();
    assert!(message.starts_with(&format!("{file}: ")), "message {message:?} does not name {file}");
    assert!(message.contains(problem), "message {message:?} does not contain {problem:?}");
}

// ---------------------------------------------------------------- OBJ

#[test]
fn obj_face_corner_forms() {
    let mesh = obj("v 0 0 0\nv 1 0 0 1.0\nv 0 1 0\nv 0 0 1\n\
                    f 1 2 3\nf 1/1 2/2 4/3\nf 1/1/1 3/2/1 4/3/1\nf 2//1 3//1 4//1\n")
    .unwrap();
    assert_eq!(mesh.positions(), &[v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.), v(0., 0., 1.)]);
    assert_eq!(mesh.indices(), &[[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]);
}

#[test]
fn obj_polygons_are_fans_from_the_first_vertex() {
    let vertices = "v 0 0 0\n".repeat(9);
    let mesh = obj(&format!("{vertices}f 1 2 3 4\nf 5 6 7 8 9\nf 9 8 7\n")).unwrap();
    let expected = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8], [8, 7, 6]];
    assert_eq!(mesh.indices(), &expected);
}

#[test]
fn obj_negative_indices_count_back_from_the_vertices_so_far() {
    let mesh = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nf -4/1 -1//2 -2\n").unwrap();
    assert_eq!(mesh.indices(), &[[0, 1, 2], [0, 3, 2]]);
}

#[test]
fn obj_skips_everything_but_positions_and_faces() {
    let text = "# comment\r\nmtllib a.mtl\r\n\r\no thing\r\ng group one\r\ns 1\r\n\
                v 0 0 0 # trailing comment\r\nv 1 0 0\r\nv 0 1 0\r\nvt 0 0\r\nvn 0 0 1\r\n\
                vp 0.5\r\nusemtl red\r\n   \r\nl 1 2\r\np 1\r\nf 1 2 3\r\n";
    let mesh = obj(text).unwrap();
    assert_eq!(mesh.indices(), &[[0, 1, 2]]);
    assert_eq!(mesh.vertex_count(), 3);
}

#[test]
fn obj_joins_continued_lines() {
    let mesh = obj("v 0 0 0\nv 1 \\\n 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 \\\n3 \\\n4\n").unwrap();
    assert_eq!(mesh.positions()[1], v(1., 0., 0.));
    assert_eq!(mesh.indices(), &[[0, 1, 2], [0, 2, 3]]);
}

#[test]
fn obj_faces_may_name_vertices_defined_later() {
    let mesh = obj("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n").unwrap();
    assert_eq!(mesh.indices(), &[[0, 1, 2]]);
}

#[test]
fn obj_no_trailing_newline_and_empty_file() {
    assert_eq!(obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3").unwrap().triangle_count(), 1);
    assert_eq!(obj("").unwrap().triangle_count(), 0);
}

#[test]
fn obj_errors_name_the_file_line_and_problem() {
    let three = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    let cases = [
        (format!("{three}v 1 abc 2\n"), "line 4: malformed number 'abc'"),
        (format!("{three}v 1 2\n"), "line 4: a vertex needs 3 coordinates, found 2"),
        (format!("{three}v 1 nan 2\n"), "line 4: coordinate 'nan' is not a finite 32-bit float"),
        (format!("{three}v 1 1e39 2\n"), "line 4: coordinate '1e39' is not a finite"),
        (format!("{three}f 1 2\n"), "line 4: a face needs at least 3 vertices, found 2"),
        (format!("{three}f 1 0 2\n"), "line 4: face index 0 is invalid"),
        (format!("{three}f 1 2 x\n"), "line 4: malformed face vertex 'x'"),
        (format!("{three}f 1/2/3/4 2 3\n"), "line 4: malformed face vertex '1/2/3/4'"),
        (format!("{three}f 1/a 2 3\n"), "line 4: malformed face vertex '1/a'"),
        (format!("{three}f 1 2 -4\n"), "line 4: face index -4 out of range (only 3 vertices so far)"),
        (
            format!("{three}f 1 2 3\n\nf 1 2 9\nv 0 0 0\n"),
            "line 6: face index 9 out of range (the file has 4 vertices)",
        ),
        (format!("{three}f 1 2 99999999999\n"), "line 4: face index 99999999999 out of range"),
        (format!("{three}frobnicate 1\n"), "line 4: unknown statement 'frobnicate'"),
        (format!("{three}f 1 2 \\\n\\\n  abc\n"), "line 4: malformed face vertex 'abc'"),
    ];
    for (text, problem) in cases {
        assert_error(obj(&text), "test.obj", problem);
    }
}

// ---------------------------------------------------------------- PLY

/// A typed value, written as text in ASCII files and in its own width in binary ones.
#[derive(Clone, Copy, Debug)]
enum Val {
    C(i8),
    Uc(u8),
    S(i16),
    Us(u16),
    I(i32),
    Ui(u32),
    F(f32),
    D(f64),
}

impl Val {
    /// `value` converted to the type named `ty` (either spelling).
    fn of(ty: &str, value: i32) -> Val {
        match ty {
            "char" | "int8" => Val::C(value as i8),
            "uchar" | "uint8" => Val::Uc(value as u8),
            "short" | "int16" => Val::S(value as i16),
            "ushort" | "uint16" => Val::Us(value as u16),
            "int" | "int32" => Val::I(value),
            "uint" | "uint32" => Val::Ui(value as u32),
            "float" | "float32" => Val::F(value as f32),
            "double" | "float64" => Val::D(value as f64),
            _ => panic!("unknown type {ty}"),
        }
    }

    fn text(self) -> String {
        match self {
            Val::C(x) => x.to_string(),
            Val::Uc(x) => x.to_string(),
            Val::S(x) => x.to_string(),
            Val::Us(x) => x.to_string(),
            Val::I(x) => x.to_string(),
            Val::Ui(x) => x.to_string(),
            Val::F(x) => format!("{x:?}"),
            Val::D(x) => format!("{x:?}"),
        }
    }

    fn bytes(self, big: bool) -> Vec<u8> {
        macro_rules! b {
            ($x:expr) => {
                if big { $x.to_be_bytes().to_vec() } else { $x.to_le_bytes().to_vec() }
            };
        }
        match self {
            Val::C(x) => b!(x),
            Val::Uc(x) => b!(x),
            Val::S(x) => b!(x),
            Val::Us(x) => b!(x),
            Val::I(x) => b!(x),
            Val::Ui(x) => b!(x),
            Val::F(x) => b!(x),
            Val::D(x) => b!(x),
        }
    }
}

const ASCII: &str = "ascii";
const LE: &str = "binary_little_endian";
const BE: &str = "binary_big_endian";

/// A PLY file: `declarations` are the header lines after `format`, and each row of `records`
/// is one element record (a list written as its count followed by its items).
fn ply(format: &str, declarations: &str, records: &[Vec<Val>]) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\n{declarations}end_header\n").into_bytes();
    for record in records {
        if format == ASCII {
            let words: Vec<String> = record.iter().map(|v| v.text()).collect();
            out.extend(words.join(" ").bytes());
            out.push(b'\n');
        } else {
            out.extend(record.iter().flat_map(|v| v.bytes(format == BE)));
        }
    }
    out
}

fn load_ply(bytes: &[u8]) -> Result<Mesh, MeshError> {
    Mesh::from_ply_bytes(bytes, "test.ply")
}

const TRIANGLE_HEADER: &str = "element vertex 3\nproperty float x\nproperty float y\n\
                               property float z\nelement face 1\n\
                               property list uchar int vertex_indices\n";

fn triangle_records() -> Vec<Vec<Val>> {
    use Val::*;
    vec![vec![F(0.), F(0.), F(0.)], vec![F(1.), F(0.), F(0.)], vec![F(0.), F(1.), F(0.)], vec![Uc(3), I(0), I(1), I(2)]]
}

fn triangle_ply(format: &str) -> Vec<u8> {
    ply(format, TRIANGLE_HEADER, &triangle_records())
}

/// Extra properties of every kind around the ones that matter, lists on the vertex element,
/// extra elements before, between and after, faces with `vertex_index`, and a quad and a
/// pentagon.
fn busy_ply(format: &str) -> Vec<u8> {
    use Val::*;
    let declarations = "comment written by the kdray tests\nobj_info nothing useful\n\
        element material 2\nproperty uchar red\nproperty list ushort double weights\n\
        element vertex 6\nproperty int16 id\nproperty double z\nproperty list char short tags\n\
        property float64 x\nproperty uchar alpha\nproperty float32 y\nproperty float nx\n\
        element edge 1\nproperty int vertex1\nproperty int vertex2\n\
        element face 3\nproperty uint flags\nproperty list uint8 uint32 vertex_index\n\
        property list uchar float texcoord\n\
        element empty 0\nproperty list uint uint never\n";
    let vertex = |id: i16, x: f64, y: f32, z: f64| vec![S(id), D(z), C(2), S(-7), S(7), D(x), Uc(255), F(y), F(0.5)];
    let records = vec![
        vec![Uc(1), Us(0)],
        vec![Uc(2), Us(2), D(0.25), D(-1e300)],
        vertex(0, 0., 0., 0.),
        vertex(1, 1., 0., 0.5),
        vertex(2, 1., 1., -0.25),
        vertex(3, 0., 1., 3.),
        vertex(4, -1., 0.5, 1e-3),
        vertex(5, 2.5, -4., 8.),
        vec![I(0), I(5)],
        vec![Ui(9), Uc(3), Ui(5), Ui(4), Ui(3), Uc(0)],
        vec![Ui(0), Uc(4), Ui(0), Ui(1), Ui(2), Ui(3), Uc(2), F(0.), F(1.)],
        vec![Ui(0), Uc(5), Ui(1), Ui(2), Ui(3), Ui(4), Ui(5), Uc(0)],
    ];
    ply(format, declarations, &records)
}

#[test]
fn ply_triangle_in_every_encoding() {
    for format in [ASCII, LE, BE] {
        let mesh = load_ply(&triangle_ply(format)).unwrap();
        assert_eq!(mesh.positions(), &[v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)], "{format}");
        assert_eq!(mesh.indices(), &[[0, 1, 2]], "{format}");
    }
}

#[test]
fn ply_extra_properties_and_elements_are_skipped() {
    for format in [ASCII, LE, BE] {
        let mesh = load_ply(&busy_ply(format)).unwrap();
        let positions =
            [v(0., 0., 0.), v(1., 0., 0.5), v(1., 1., -0.25), v(0., 1., 3.), v(-1., 0.5, 1e-3), v(2.5, -4., 8.)];
        assert_eq!(mesh.positions(), &positions, "{format}");
        let fans = [[5, 4, 3], [0, 1, 2], [0, 2, 3], [1, 2, 3], [1, 3, 4], [1, 4, 5]];
        assert_eq!(mesh.indices(), &fans, "{format}");
    }
}

#[test]
fn ply_every_scalar_type_for_coordinates_and_indices() {
    let types = [
        "char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "float32", "float64",
    ];
    let integers = types.iter().filter(|t| !t.contains("float") && **t != "double");
    for (coord, index) in types.iter().zip(integers.cycle()) {
        let declarations = format!(
            "element vertex 3\nproperty {coord} x\nproperty {coord} y\nproperty {coord} z\n\
             element face 1\nproperty list {index} {index} vertex_indices\n"
        );
        let val = |x| Val::of(coord, x);
        let records = vec![
            vec![val(0), val(0), val(0)],
            vec![val(1), val(0), val(2)],
            vec![val(0), val(1), val(0)],
            vec![Val::of(index, 3), Val::of(index, 2), Val::of(index, 1), Val::of(index, 0)],
        ];
        for format in [ASCII, LE, BE] {
            let mesh = load_ply(&ply(format, &declarations, &records)).unwrap();
            assert_eq!(mesh.positions()[1], v(1., 0., 2.), "{coord} {index} {format}");
            assert_eq!(mesh.indices(), &[[2, 1, 0]], "{coord} {index} {format}");
        }
    }
}

#[test]
fn ply_faces_may_come_before_vertices() {
    use Val::*;
    let declarations = "element face 1\nproperty list uchar int vertex_indices\n\
                        element vertex 3\nproperty float x\nproperty float y\nproperty float z\n";
    let records = [vec![Uc(3), I(2), I(1), I(0)], vec![F(0.); 3], vec![F(1.); 3], vec![F(2.); 3]];
    for format in [ASCII, LE, BE] {
        let mesh = load_ply(&ply(format, declarations, &records)).unwrap();
        assert_eq!(mesh.indices(), &[[2, 1, 0]]);
        assert_eq!(mesh.positions()[2], v(2., 2., 2.));
    }
}

#[test]
fn ply_without_faces_has_no_triangles() {
    let declarations = "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n";
    let mesh = load_ply(&ply(LE, declarations, &[vec![Val::F(1.); 3]])).unwrap();
    assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (1, 0));
    let empty_faces = format!("{declarations}element face 0\nproperty int unrelated\n");
    let mesh = load_ply(&ply(ASCII, &empty_faces, &[vec![Val::F(1.); 3]])).unwrap();
    assert_eq!(mesh.triangle_count(), 0);
}

#[test]
fn ply_tolerates_crlf_blank_lines_and_binary_comments() {
    let text = b"ply\r\nformat ascii 1.0\r\ncomment caf\xe9 \xff\r\nelement vertex 3\r\n\
                 property float x\r\nproperty float y\r\nproperty float z\r\n\r\n\
                 element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
                 0 0 0\r\n\r\n  1\t0 0  \r\n0 1 0\r\n3 0 1 2\r\n\r\n";
    let mesh = load_ply(text).unwrap();
    let positions = [v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)];
    assert_eq!(mesh.positions(), &positions);
    assert_eq!(mesh.indices(), &[[0, 1, 2]]);
}

#[test]
fn ply_binary_truncation_names_the_element_and_record() {
    let full = triangle_ply(LE);
    let header_len = full.len() - 3 * 12 - 13;
    assert_error(
        load_ply(&full[..header_len + 12 + 5]),
        "test.ply",
        "truncated: expected 3 vertex elements, data ends in vertex 1",
    );
    assert_error(
        load_ply(&full[..full.len() - 1]),
        "test.ply",
        "truncated: expected 1 face elements, data ends in face 0",
    );
    assert_error(
        load_ply(&full[..header_len]),
        "test.ply",
        "truncated: expected 3 vertex elements, data ends in vertex 0",
    );
}

#[test]
fn ply_header_errors_name_the_file_line_and_problem() {
    let files = [
        ("plx\nformat ascii 1.0\nend_header\n", "not a PLY file"),
        ("", "not a PLY file"),
        ("ply\nformat ascii 1.0\nelement vertex 0\n", "no 'end_header' line"),
        ("ply\nelement vertex 0\nend_header\n", "the header has no 'format' line"),
        ("ply\nformat ascii 2.0\nend_header\n", "line 2: unsupported PLY version '2.0'"),
        ("ply\nformat binary_middle_endian 1.0\n", "line 2: unknown format"),
        ("ply\nformat ascii 1.0\nformat ascii 1.0\n", "line 3: a second 'format' line"),
    ];
    for (text, problem) in files {
        assert_error(load_ply(text.as_bytes()), "test.ply", problem);
    }
    let xyz = "element vertex 0\nproperty float x\nproperty float y\nproperty float z\n";
    let face = |list: &str| format!("{xyz}element face 1\nproperty {list}\n");
    let declarations = [
        ("property float x\n".into(), "line 3: property 'x' comes before any element"),
        ("element vertex -5\n".into(), "line 3: element 'vertex' has a negative count -5"),
        ("element vertex many\n".into(), "element 'vertex' has an invalid count 'many'"),
        ("element vertex 1\nproperty quad x\n".into(), "line 4: unknown type 'quad'"),
        ("element v 1\nproperty list float int x\n".into(), "count type of list 'x' is not an"),
        ("element vertex 1\nproperty float\n".into(), "cannot read property 'float'"),
        ("elephant 3\n".into(), "header line 3: cannot read 'elephant 3'"),
        ("element vertex 0\nelement vertex 0\n".into(), "a second 'vertex' element"),
        ("element face 0\n".into(), "the file has no vertex element"),
        (xyz.replace("property float z\n", ""), "the vertex element has no 'z' property"),
        (xyz.replace("float z", "list uchar float z"), "vertex property 'z' is a list"),
        (face("list uchar int indices"), "the face element has no 'vertex_indices' list"),
        (face("list uchar float vertex_indices"), "index property is not an integer list"),
        (face("int vertex_indices"), "index property is not an integer list"),
        (xyz.replace(" 0\n", " 5000000000\n"), "5000000000 vertices are too many"),
    ];
    for (text, problem) in declarations {
        assert_error(load_ply(&ply(ASCII, &text, &[])), "test.ply", problem);
    }
}

#[test]
fn ply_data_errors_name_the_file_record_and_problem() {
    use Val::*;
    let tri = triangle_records();
    let with = |record: usize, values: Vec<Val>| {
        let mut records = tri.clone();
        records[record] = values;
        records
    };
    let header = TRIANGLE_HEADER;
    let extra = [tri.clone(), vec![vec![Uc(0)]]].concat();
    let signed_count = header.replace("uchar int", "char int");
    let cases = [
        (LE, header, with(3, vec![Uc(3), I(0), I(1), I(3)]), "face 0 at byte"),
        (LE, header, with(3, vec![Uc(3), I(0), I(1), I(3)]), "vertex index 3 out of range (3 v"),
        (BE, header, with(3, vec![Uc(3), I(0), I(-1), I(2)]), "vertex index -1 out of range"),
        (LE, header, with(3, vec![Uc(2), I(0), I(1)]), "a face needs at least 3 vertices, found 2"),
        (LE, &signed_count, with(3, vec![C(-1)]), "negative list length -1"),
        (LE, header, extra.clone(), "1 bytes of unexpected data after the last element"),
        (ASCII, header, extra, "line 14: unexpected data after the last element"),
        (ASCII, header, with(3, vec![Uc(3), I(0), I(1), F(2.5)]), "face 0 at line 13: malformed"),
        (ASCII, header, with(3, vec![I(300), I(0), I(1), I(2)]), "300 is out of range for type uchar"),
        (LE, header, with(0, vec![F(0.), F(f32::NAN), F(0.)]), "vertex 0 has a NaN or infinite"),
        (ASCII, header, with(1, vec![F(0.), F(1.)]), "vertex 1 at line 11: the line ends inside the record"),
        (
            ASCII,
            header,
            with(0, vec![F(0.), F(0.), F(0.), F(5.)]),
            "vertex 0 at line 10: extra value '5.0' after the record",
        ),
        (ASCII, header, tri[..2].to_vec(), "expected 3 vertex elements, data ends in vertex 2"),
    ];
    for (format, declarations, records, problem) in cases {
        assert_error(load_ply(&ply(format, declarations, &records)), "test.ply", problem);
    }
    let bad_number = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n\
                       property float y\nproperty float z\nend_header\n\n1 2 abc\n";
    assert_error(load_ply(bad_number), "test.ply", "vertex 0 at line 9: malformed number 'abc'");
}

// ---------------------------------------------------------------- .cs350_binary

/// A `.cs350_binary` file: header, `floats` (vertex data) and `indices`.
fn cs350(vertex_count: u32, flags: [u8; 3], floats: &[f32], indices: &[i32]) -> Vec<u8> {
    let mut out = b"CS350".to_vec();
    out.extend(vertex_count.to_le_bytes());
    out.extend((indices.len() as u32).to_le_bytes());
    out.extend(flags);
    out.extend(floats.iter().flat_map(|f| f.to_le_bytes()));
    out.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    out
}

fn load_cs350(bytes: &[u8]) -> Result<Mesh, MeshError> {
    Mesh::from_cs350_bytes(bytes, "test.cs350_binary")
}

/// Four vertices with positions `(i, 2i, 3i)` and, per the flags, normals and UVs as filler.
fn cs350_vertices(normals: bool, uvs: bool) -> Vec<f32> {
    let mut floats = Vec::new();
    for i in 0..4 {
        let i = i as f32;
        floats.extend([i, 2. * i, 3. * i]);
        if normals {
            floats.extend([0., 0., -1.]);
        }
        if uvs {
            floats.extend([0.25, f32::NAN]);
        }
    }
    floats
}

#[test]
fn cs350_indexed_and_soup_with_every_stride() {
    for (normals, uvs) in [(false, false), (true, false), (false, true), (true, true)] {
        let flags = [1, normals as u8, uvs as u8];
        let floats = cs350_vertices(normals, uvs);
        let indexed = load_cs350(&cs350(4, flags, &floats, &[0, 1, 2, 3, 2, 1])).unwrap();
        assert_eq!(indexed.positions()[3], v(3., 6., 9.));
        assert_eq!(indexed.indices(), &[[0, 1, 2], [3, 2, 1]]);

        let three = &floats[..floats.len() / 4 * 3];
        let soup = load_cs350(&cs350(3, flags, three, &[])).unwrap();
        assert_eq!(soup.positions(), &[v(0., 0., 0.), v(1., 2., 3.), v(2., 4., 6.)]);
        assert_eq!(soup.indices(), &[[0, 1, 2]]);
    }
}

#[test]
fn cs350_errors_name_the_file_and_problem() {
    let floats = cs350_vertices(false, false);
    let good = cs350(4, [1, 0, 0], &floats, &[0, 1, 2]);
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (b"CS351xxxxxxxxxxxxxxxx".to_vec(), "not a .cs350_binary file"),
        (b"CS".to_vec(), "not a .cs350_binary file"),
        (b"CS350\x03\x00".to_vec(), "truncated: the header needs 16 bytes, the file has 7"),
        (
            good[..good.len() - 1].to_vec(),
            "truncated: 4 vertices of 12 bytes and 3 indices need 76 bytes, the file has 75",
        ),
        (cs350(u32::MAX, [1, 1, 1], &[], &[]), "truncated: 4294967295 vertices of 32 bytes"),
        ([good.clone(), vec![0]].concat(), "1 trailing bytes after the mesh data"),
        (cs350(4, [1, 0, 0], &floats, &[]), "a non-indexed mesh needs a multiple of 3 vertices, but it has 4"),
        (cs350(4, [1, 0, 0], &floats, &[0, 1]), "the index count 2 is not a multiple of 3"),
        (cs350(4, [1, 0, 0], &floats, &[0, 1, 2, 3, 4, 0]), "index 4 (triangle 1) is 4, out of range for 4 vertices"),
        (cs350(4, [1, 0, 0], &floats, &[0, -1, 2]), "index 1 (triangle 0) is -1, out of range"),
        (cs350(0, [0, 0, 0], &[], &[]), "the positions flag is 0, but it must be 1"),
        (cs350(0, [1, 2, 0], &[], &[]), "the normals flag is 2, but it must be 0 or 1"),
        (
            cs350(3, [1, 0, 0], &[0., 0., 0., f32::INFINITY, 0., 0., 0., 1., 0.], &[]),
            "vertex 1 has a NaN or infinite coordinate",
        ),
    ];
    for (bytes, problem) in cases {
        assert_error(load_cs350(&bytes), "test.cs350_binary", problem);
    }
}

// ---------------------------------------------------------------- Mesh::load

#[test]
fn load_dispatches_on_the_extension_case_insensitively() {
    let square = Mesh::load(manifest_path("tests/data/square.obj")).unwrap();
    assert_eq!(square.indices(), &[[0, 1, 2], [0, 2, 3]]);
    let triangle = Mesh::load(manifest_path("tests/data/triangle.PLY")).unwrap();
    let soup = Mesh::load(manifest_path("tests/data/triangle.cs350_binary")).unwrap();
    assert_eq!(triangle, soup);
    assert_eq!(triangle.positions(), &[v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)]);
    assert_eq!(MeshFormat::from_path("a/b.Cs350_Binary").unwrap(), MeshFormat::Cs350);
    assert_eq!(MeshFormat::from_path("x.OBJ").unwrap(), MeshFormat::Obj);
}

#[test]
fn load_rejects_unknown_extensions_before_opening() {
    let err = Mesh::load("no/such/mesh.xyz").unwrap_err().to_string();
    assert_eq!(err, "no/such/mesh.xyz: unknown mesh format '.xyz' (expected .obj, .ply or .cs350_binary)");
    let err = Mesh::load("no/such/mesh").unwrap_err().to_string();
    assert_eq!(err, "no/such/mesh: unknown mesh format '' (expected .obj, .ply or .cs350_binary)");
}

#[test]
fn load_reports_io_errors_with_the_path() {
    let err = Mesh::load("no/such/mesh.ply").unwrap_err();
    assert!(matches!(err, MeshError::Io { .. }), "{err:?}");
    assert!(err.to_string().starts_with("no/such/mesh.ply: "), "{err}");
}

#[test]
fn load_reports_parse_errors_with_the_path() {
    let path = std::env::temp_dir().join(format!("kdray-mesh-test-{}.ply", std::process::id()));
    std::fs::write(&path, "v 0 0 0\n").unwrap();
    let result = Mesh::load(&path);
    std::fs::remove_file(&path).unwrap();
    let expected = format!("{}: not a PLY file (it does not start with 'ply')", path.display());
    assert_eq!(result.unwrap_err().to_string(), expected);
}

// ---------------------------------------------------------------- bundled assets

#[test]
fn bundled_assets_load_with_their_documented_counts() {
    let assets = [
        ("bunny.ply", 35_947, 69_451),
        ("spot.ply", 2_930, 5_856),
        ("cornell_box_original.ply", 72, 36),
        ("teapot_mcguire.ply", 7_850, 15_704),
    ];
    for (name, vertices, triangles) in assets {
        let mesh = Mesh::load(manifest_path("assets").join(name)).unwrap();
        assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (vertices, triangles), "{name}");
    }
}

// ---------------------------------------------------------------- robustness

/// Valid files of every format, as seeds for truncation and mutation.
fn seeds() -> Vec<(MeshFormat, Vec<u8>)> {
    let floats = cs350_vertices(true, true);
    vec![
        (MeshFormat::Obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1/1 2/2/2 -1//3 4\n".to_vec()),
        (MeshFormat::Ply, busy_ply(ASCII)),
        (MeshFormat::Ply, busy_ply(LE)),
        (MeshFormat::Ply, busy_ply(BE)),
        (MeshFormat::Cs350, cs350(4, [1, 1, 1], &floats, &[0, 1, 2, 3, 2, 1])),
        (MeshFormat::Cs350, cs350(3, [1, 0, 1], &cs350_vertices(false, true)[..15], &[])),
    ]
}

fn parse(format: MeshFormat, bytes: &[u8]) -> Result<Mesh, MeshError> {
    Mesh::from_bytes(format, bytes, "fuzz")
}

#[test]
fn every_truncation_of_a_binary_file_is_an_error() {
    for (format, bytes) in seeds() {
        assert!(parse(format, &bytes).is_ok(), "seed {format:?} must be valid");
        for len in 0..bytes.len() {
            let result = parse(format, &bytes[..len]);
            let binary = format == MeshFormat::Cs350 || bytes.starts_with(b"ply\nformat binary");
            assert!(!binary || result.is_err(), "{format:?} cut to {len} bytes was accepted");
        }
    }
}

#[test]
fn huge_counts_fail_without_allocating() {
    let declarations = "element vertex 4294967295\nproperty float x\nproperty float y\n\
                        property float z\nelement face 18446744073709551615\n\
                        property list uint uint vertex_indices\n\
                        element nothing 18446744073709551615\n";
    for format in [ASCII, LE, BE] {
        assert_error(load_ply(&ply(format, declarations, &[])), "test.ply", "truncated");
    }
    use Val::*;
    let one_face = "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                    element face 1\nproperty list uint uint vertex_indices\n";
    let mut records = triangle_records();
    records[3] = vec![Ui(u32::MAX), Ui(0), Ui(1), Ui(2)];
    assert_error(load_ply(&ply(LE, one_face, &records)), "test.ply", "data ends in face 0");
    let vertices = "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                    property list uint double junk\n";
    let records = vec![vec![F(0.), F(0.), F(0.), Ui(u32::MAX)]];
    assert_error(load_ply(&ply(BE, vertices, &records)), "test.ply", "data ends in vertex 0");
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        for format in [MeshFormat::Obj, MeshFormat::Ply, MeshFormat::Cs350] {
            let _ = parse(format, &bytes);
        }
    }

    #[test]
    fn arbitrary_bodies_never_panic(
        seed in 0..6usize,
        body in proptest::collection::vec(any::<u8>(), 0..256),
    ) {
        // A real header followed by garbage reaches the body decoders.
        let (format, bytes) = &seeds()[seed];
        let keep = match format {
            MeshFormat::Ply => bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11,
            MeshFormat::Cs350 => 16,
            MeshFormat::Obj => 0,
        };
        let _ = parse(*format, &[&bytes[..keep], &body[..]].concat());
    }

    #[test]
    fn mutated_files_never_panic(
        seed in 0..6usize,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let (format, mut bytes) = seeds().swap_remove(seed);
        for (at, byte) in edits {
            let i = at.index(bytes.len());
            bytes[i] = byte;
        }
        let _ = parse(format, &bytes);
    }
}

// ---------------------------------------------------------------- ../shared/models (ignored)

/// Loads `../shared/models/<name>`, failing clearly when the directory is not there.
fn shared(name: &str) -> Mesh {
    let path = manifest_path("../shared/models").join(name);
    assert!(path.exists(), "{} is missing: these tests need the shared models", path.display());
    Mesh::load(&path).unwrap()
}

#[test]
#[ignore = "needs ../shared/models"]
fn mesh_shared_ply_counts() {
    // Counts from ../shared/models/README.md.
    let models = [
        ("bunny.ply", 35_947, 69_451),
        ("bunny_res2.ply", 8_171, 16_301),
        ("bunny_res3.ply", 1_889, 3_851),
        ("bunny_res4.ply", 453, 948),
        ("bunny_holefilled_mcguire.ply", 72_027, 144_046),
        ("dragon.ply", 437_645, 871_414),
        ("dragon_res2.ply", 100_250, 202_520),
        ("dragon_res3.ply", 22_998, 47_794),
        ("dragon_res4.ply", 5_205, 11_102),
        ("armadillo.ply", 172_974, 345_944),
        ("lucy_100k.ply", 49_987, 99_970),
        ("sponza_dabrovic.ply", 60_848, 66_450),
        ("sibenik.ply", 40_981, 75_284),
        ("cornell_box_original.ply", 72, 36),
        ("teapot_newell.ply", 3_644, 6_320),
        ("teapot_mcguire.ply", 7_850, 15_704),
        ("suzanne.ply", 507, 968),
        ("spot.ply", 2_930, 5_856),
        ("mori_knob.ply", 6_091, 11_970),
        ("lost_empire.ply", 97_077, 224_998),
        ("sports_car.ply", 163_590, 300_603),
        ("conference.ply", 194_399, 331_179),
    ];
    for (name, vertices, triangles) in models {
        let mesh = shared(name);
        assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (vertices, triangles), "{name}");
    }
}

#[test]
#[ignore = "needs ../shared/models"]
fn mesh_shared_degenerate_triangle_counts() {
    let count = |mesh: &Mesh| mesh.triangles().filter(|t| t.is_degenerate()).count();
    assert_eq!(count(&shared("dragon.ply")), 108);
    assert_eq!(count(&shared("sports_car.ply")), 201);
    assert_eq!(count(&shared("bunny.ply")), 0);
}

#[test]
#[ignore = "needs ../shared/models"]
fn mesh_shared_obj_matches_its_ply() {
    let obj = shared("cornell_box/CornellBox-Original.obj");
    assert_eq!((obj.vertex_count(), obj.triangle_count()), (72, 36));
    assert_eq!(obj, shared("cornell_box_original.ply"));
    let sphere = shared("cornell_box/CornellBox-Sphere.obj");
    assert_eq!((sphere.vertex_count(), sphere.triangle_count()), (1_116, 2_188));
}

#[test]
#[ignore = "needs ../shared/models"]
fn mesh_shared_cs350_counts_and_bounds() {
    let models = [
        ("avocado", 682, v(-2.12809, -0.00477386, -1.3809), v(2.12809, 6.28481, 1.3809)),
        ("bunny", 4_968, v(-2.83141, -1.85038, -5.60988), v(1.82336, 1.76144, -0.999297)),
        ("bunny-dense", 110_168, v(-2.83111, -1.85087, -5.60988), v(1.8238, 1.76085, -0.996822)),
        ("suzanne", 3_936, v(-6.68457, 0.126955, -4.00391), v(6.68457, 9.75097, 4.12842)),
    ];
    for (name, triangles, min, max) in models {
        let mesh = shared(&format!("cs350/{name}.cs350_binary"));
        assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (3 * triangles, triangles));
        let bounds = mesh.bounds();
        // The README prints six significant digits.
        assert!((bounds.min - min).abs().max_element() < 1e-4, "{name}: {bounds:?}");
        assert!((bounds.max - max).abs().max_element() < 1e-4, "{name}: {bounds:?}");
    }
}

#[test]
#[ignore = "needs ../shared/models; prints the load time"]
fn mesh_shared_dragon_loads_fast() {
    let path = manifest_path("../shared/models/dragon.ply");
    assert!(path.exists(), "{} is missing", path.display());
    let best = (0..5)
        .map(|_| {
            let start = std::time::Instant::now();
            let mesh = Mesh::load(&path).unwrap();
            assert_eq!(mesh.triangle_count(), 871_414);
            start.elapsed()
        })
        .min()
        .unwrap();
    println!("dragon.ply: best of 5 loads {best:?}");
    // Generous, so that a busy machine does not fail it; expect well under 0.1 s.
    assert!(best.as_secs_f64() < 0.5, "dragon.ply took {best:?}");
}
