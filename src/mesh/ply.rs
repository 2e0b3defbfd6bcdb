//! Stanford PLY: ASCII, binary little-endian and binary big-endian, with any elements and
//! properties.
//!
//! Only `vertex` (its `x`, `y`, `z`) and `face` (its `vertex_indices` or `vertex_index` list)
//! are kept; every other element and property is read past. The body is decoded by one
//! generic record reader over a [`Records`] source, so ASCII and both byte orders share the
//! same element logic and the binary paths compile to straight-line code without dynamic
//! dispatch.

use super::{Parsed, quoted};
use crate::geometry::Vec3;

/// Parses a whole PLY file.
pub(super) fn parse(bytes: &[u8]) -> Parsed {
    let header = Header::parse(bytes)?;
    let body = bytes.get(header.body_start..).unwrap_or_default();
    match header.encoding {
        Encoding::Ascii => read_body(&header, Ascii::new(body, header.body_line)),
        Encoding::LittleEndian => read_body(&header, Binary::<false>::new(bytes, header.body_start)),
        Encoding::BigEndian => read_body(&header, Binary::<true>::new(bytes, header.body_start)),
    }
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    /// The type for a header type name, in either the old or the sized spelling.
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// The header spelling, for messages.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The values an integer type holds (for checking ASCII data).
    fn range(self) -> (i64, i64) {
        match self {
            Scalar::I8 => (i8::MIN.into(), i8::MAX.into()),
            Scalar::U8 => (0, u8::MAX.into()),
            Scalar::I16 => (i16::MIN.into(), i16::MAX.into()),
            Scalar::U16 => (0, u16::MAX.into()),
            Scalar::I32 => (i32::MIN.into(), i32::MAX.into()),
            Scalar::U32 => (0, u32::MAX.into()),
            Scalar::F32 | Scalar::F64 => (i64::MIN, i64::MAX),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

/// What one property declares: a single value, or a count followed by that many items.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

/// The parsed header and where the body starts.
#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first body byte.
    body_start: usize,
    /// Line number of the first body line (for ASCII messages).
    body_line: usize,
}

impl Header {
    fn parse(bytes: &[u8]) -> Result<Header, String> {
        let mut lines = bytes.split_inclusive(|&b| b == b'\n');
        let magic = lines.next().unwrap_or_default();
        if magic.trim_ascii_end() != b"ply" {
            return Err("not a PLY file (it does not start with 'ply')".into());
        }
        let mut header =
            Header { encoding: Encoding::Ascii, elements: Vec::new(), body_start: magic.len(), body_line: 2 };
        let mut format = None;
        for line in lines {
            let number = header.body_line;
            header.body_start += line.len();
            header.body_line += 1;
            let done = header.line(line.trim_ascii(), &mut format).map_err(|e| format!("header line {number}: {e}"))?;
            if done {
                header.encoding = format.ok_or("the header has no 'format' line")?;
                return Ok(header);
            }
        }
        Err("the header has no 'end_header' line".into())
    }

    /// Reads one header line; true at `end_header`.
    fn line(&mut self, line: &[u8], format: &mut Option<Encoding>) -> Result<bool, String> {
        // Comments may hold any bytes, so they are recognised before decoding the line.
        let keyword = line.split(u8::is_ascii_whitespace).next().unwrap_or_default();
        if line.is_empty() || keyword == b"comment" || keyword == b"obj_info" {
            return Ok(false);
        }
        let text = std::str::from_utf8(line).map_err(|_| "the line is not valid text")?;
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => return Ok(true),
            ["format", encoding, version] => {
                if format.is_some() {
                    return Err("a second 'format' line".into());
                }
                *format = Some(parse_format(encoding, version)?);
            }
            ["element", name, count] => self.element(name, count)?,
            ["property", rest @ ..] => self.property(rest)?,
            _ => return Err(format!("cannot read {}", quoted(line))),
        }
        Ok(false)
    }

    fn element(&mut self, name: &str, count: &str) -> Result<(), String> {
        let count: u64 = count.parse().map_err(|_| {
            if count.starts_with('-') {
                format!("element '{name}' has a negative count {count}")
            } else {
                let count = quoted(count.as_bytes());
                format!("element '{name}' has an invalid count {count}")
            }
        })?;
        // A second vertex or face element would make it unclear which one is the mesh.
        let must_be_unique = name == "vertex" || name == "face";
        if must_be_unique && self.elements.iter().any(|e| e.name == name) {
            return Err(format!("a second '{name}' element"));
        }
        self.elements.push(Element { name: name.into(), count, properties: Vec::new() });
        Ok(())
    }

    fn property(&mut self, words: &[&str]) -> Result<(), String> {
        let scalar =
            |name: &str| Scalar::from_name(name).ok_or_else(|| format!("unknown type {}", quoted(name.as_bytes())));
        let (kind, name) = match *words {
            ["list", count, item, name] => {
                let (count, item) = (scalar(count)?, scalar(item)?);
                if !count.is_integer() {
                    return Err(format!("the count type of list '{name}' is not an integer type"));
                }
                (Kind::List { count, item }, name)
            }
            [ty, name] if ty != "list" => (Kind::Scalar(scalar(ty)?), name),
            _ => {
                return Err(format!("cannot read property {}", quoted(words.join(" ").as_bytes())));
            }
        };
        let element = self.elements.last_mut().ok_or_else(|| format!("property '{name}' comes before any element"))?;
        element.properties.push(Property { name: name.into(), kind });
        Ok(())
    }
}

fn parse_format(encoding: &str, version: &str) -> Result<Encoding, String> {
    let encoding = match encoding {
        "ascii" => Encoding::Ascii,
        "binary_little_endian" => Encoding::LittleEndian,
        "binary_big_endian" => Encoding::BigEndian,
        _ => return Err(format!("unknown format {}", quoted(encoding.as_bytes()))),
    };
    match version {
        "1.0" => Ok(encoding),
        _ => Err(format!("unsupported PLY version {}", quoted(version.as_bytes()))),
    }
}

/// What the record reader does with one property.
#[derive(Clone, Copy, Debug)]
enum Action {
    /// Store the value as coordinate `0..3` of the vertex.
    Coord(usize, Scalar),
    /// Read a face's vertex index list and fan-triangulate it.
    Indices { count: Scalar, item: Scalar },
    /// Read past one value.
    Skip(Scalar),
    /// Read past a list.
    SkipList { count: Scalar, item: Scalar },
}

/// The actions for every property of `element`, checking that a vertex element has `x`, `y`
/// and `z` and that a face element with faces has an index list.
fn plan(element: &Element) -> Result<Vec<Action>, String> {
    let mut actions: Vec<Action> = element
        .properties
        .iter()
        .map(|p| match p.kind {
            Kind::Scalar(ty) => Action::Skip(ty),
            Kind::List { count, item } => Action::SkipList { count, item },
        })
        .collect();
    let find = |name: &str| element.properties.iter().position(|p| p.name == name);
    match element.name.as_str() {
        "vertex" => {
            for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
                let i = find(name).ok_or(format!("the vertex element has no '{name}' property"))?;
                match element.properties[i].kind {
                    Kind::Scalar(ty) => actions[i] = Action::Coord(axis, ty),
                    Kind::List { .. } => return Err(format!("vertex property '{name}' is a list")),
                }
            }
        }
        "face" => {
            let list = find("vertex_indices").or_else(|| find("vertex_index"));
            match list.map(|i| (i, element.properties[i].kind)) {
                Some((i, Kind::List { count, item })) if item.is_integer() => {
                    actions[i] = Action::Indices { count, item };
                }
                Some(_) => {
                    return Err("the face vertex index property is not an integer list".into());
                }
                None if element.count > 0 => {
                    return Err("the face element has no 'vertex_indices' list".into());
                }
                None => {}
            }
        }
        _ => {}
    }
    Ok(actions)
}

/// Why reading a value failed.
#[derive(Debug)]
enum Stop {
    /// The data ran out.
    End,
    /// The data is there but wrong.
    Bad(String),
}

/// A source of body values: binary of either byte order, or ASCII text.
trait Records {
    /// A value of type `ty` as a coordinate.
    fn coord(&mut self, ty: Scalar) -> Result<f32, Stop>;
    /// A value of integer type `ty`.
    fn int(&mut self, ty: Scalar) -> Result<i64, Stop>;
    /// Reads past `n` values of type `ty`.
    fn skip(&mut self, ty: Scalar, n: u64) -> Result<(), Stop>;
    /// Called before each record: ASCII records start on a new line.
    fn begin_record(&mut self) -> Result<(), Stop> {
        Ok(())
    }
    /// Called after each record: ASCII records end with their line.
    fn end_record(&mut self) -> Result<(), Stop> {
        Ok(())
    }
    /// An upper bound on the values left, to size allocations by the data rather than by
    /// counts from the header, which may be absurd.
    fn values_left(&self) -> usize;
    /// Where the reader is, for messages: `line 12` or `byte 345`.
    fn here(&self) -> String;
    /// Checks that nothing follows the last element.
    fn finish(self) -> Result<(), String>;
}

/// Positions and triangles as they are read.
struct Output {
    vertex_count: u32,
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
}

fn read_body<R: Records>(header: &Header, mut records: R) -> Parsed {
    let vertex_count = header.elements.iter().find(|e| e.name == "vertex").map(|e| e.count);
    let vertex_count = vertex_count.ok_or("the file has no vertex element")?;
    let vertex_count = u32::try_from(vertex_count)
        .map_err(|_| format!("{vertex_count} vertices are too many (at most {})", u32::MAX))?;
    let mut mesh = Output { vertex_count, positions: Vec::new(), triangles: Vec::new() };
    // Planning every element first reports header problems before any data problem.
    let plans = header.elements.iter().map(plan).collect::<Result<Vec<_>, _>>()?;
    for (element, actions) in header.elements.iter().zip(&plans) {
        read_element(element, actions, &mut records, &mut mesh).map_err(|(record, stop)| {
            let name = &element.name;
            match stop {
                Stop::End => {
                    format!("truncated: expected {} {name} elements, data ends in {name} {record}", element.count)
                }
                Stop::Bad(e) => format!("{name} {record} at {}: {e}", records.here()),
            }
        })?;
    }
    records.finish()?;
    Ok((mesh.positions, mesh.triangles))
}

/// Reads every record of `element`; on failure returns the 0-based record number.
fn read_element<R: Records>(
    element: &Element,
    actions: &[Action],
    records: &mut R,
    mesh: &mut Output,
) -> Result<(), (u64, Stop)> {
    // Without properties a record has no data; this also keeps a huge count from spinning.
    if actions.is_empty() {
        return Ok(());
    }
    let per_record = actions.len().max(3);
    let capacity = element.count.min((records.values_left() / per_record) as u64) as usize;
    let is_vertex = element.name == "vertex";
    match element.name.as_str() {
        "vertex" => mesh.positions.reserve(capacity),
        "face" => mesh.triangles.reserve(capacity),
        _ => {}
    }
    for record in 0..element.count {
        let xyz = read_record(actions, records, mesh).map_err(|stop| (record, stop))?;
        if is_vertex {
            mesh.positions.push(Vec3::from_array(xyz));
        }
    }
    Ok(())
}

/// Reads one record, adding any face to `mesh`; returns the coordinates it held (zero for
/// records without them).
fn read_record<R: Records>(actions: &[Action], records: &mut R, mesh: &mut Output) -> Result<[f32; 3], Stop> {
    records.begin_record()?;
    let mut xyz = [0.0; 3];
    for &action in actions {
        match action {
            Action::Coord(axis, ty) => {
                let value = records.coord(ty)?;
                if let Some(slot) = xyz.get_mut(axis) {
                    *slot = value;
                }
            }
            Action::Indices { count, item } => {
                let n = list_len(records, count)?;
                fan(records, n, item, mesh)?;
            }
            Action::Skip(ty) => records.skip(ty, 1)?,
            Action::SkipList { count, item } => {
                let n = list_len(records, count)?;
                records.skip(item, n)?;
            }
        }
    }
    records.end_record()?;
    Ok(xyz)
}

fn list_len<R: Records>(records: &mut R, count: Scalar) -> Result<u64, Stop> {
    let n = records.int(count)?;
    u64::try_from(n).map_err(|_| Stop::Bad(format!("negative list length {n}")))
}

/// Reads a face of `n` indices as the triangles (v0, vi, vi+1).
fn fan<R: Records>(records: &mut R, n: u64, item: Scalar, mesh: &mut Output) -> Result<(), Stop> {
    if n < 3 {
        return Err(Stop::Bad(format!("a face needs at least 3 vertices, found {n}")));
    }
    let count = mesh.vertex_count;
    let mut index = || {
        let v = records.int(item)?;
        u32::try_from(v)
            .ok()
            .filter(|&v| v < count)
            .ok_or_else(|| Stop::Bad(format!("vertex index {v} out of range ({count} vertices)")))
    };
    let first = index()?;
    let mut previous = index()?;
    for _ in 2..n {
        let next = index()?;
        mesh.triangles.push([first, previous, next]);
        previous = next;
    }
    Ok(())
}

/// Binary body values; `BIG` selects big-endian.
struct Binary<'a, const BIG: bool> {
    /// The whole file, so that positions in messages are file offsets.
    bytes: &'a [u8],
    pos: usize,
}

impl<'a, const BIG: bool> Binary<'a, BIG> {
    fn new(bytes: &'a [u8], pos: usize) -> Self {
        Binary { bytes, pos }
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], Stop> {
        let chunk = self.bytes.get(self.pos..).and_then(|rest| rest.first_chunk::<N>());
        let chunk = *chunk.ok_or(Stop::End)?;
        self.pos += N;
        Ok(chunk)
    }
}

/// Decodes the next value of type `$t` in the reader's byte order.
macro_rules! decode {
    ($reader:expr, $t:ty) => {{
        let bytes = $reader.take::<{ size_of::<$t>() }>()?;
        if BIG { <$t>::from_be_bytes(bytes) } else { <$t>::from_le_bytes(bytes) }
    }};
}

impl<const BIG: bool> Records for Binary<'_, BIG> {
    fn coord(&mut self, ty: Scalar) -> Result<f32, Stop> {
        Ok(match ty {
            Scalar::F32 => decode!(self, f32),
            Scalar::F64 => decode!(self, f64) as f32,
            _ => self.int(ty)? as f32,
        })
    }

    fn int(&mut self, ty: Scalar) -> Result<i64, Stop> {
        Ok(match ty {
            Scalar::I8 => decode!(self, i8).into(),
            Scalar::U8 => decode!(self, u8).into(),
            Scalar::I16 => decode!(self, i16).into(),
            Scalar::U16 => decode!(self, u16).into(),
            Scalar::I32 => decode!(self, i32).into(),
            Scalar::U32 => decode!(self, u32).into(),
            // The header rejects float counts and indices, so this is never reached.
            Scalar::F32 | Scalar::F64 => {
                return Err(Stop::Bad("float value used as an integer".into()));
            }
        })
    }

    fn skip(&mut self, ty: Scalar, n: u64) -> Result<(), Stop> {
        let left = self.bytes.len().saturating_sub(self.pos);
        let len = usize::try_from(n).ok().and_then(|n| n.checked_mul(ty.size()));
        match len {
            Some(len) if len <= left => {
                self.pos += len;
                Ok(())
            }
            _ => Err(Stop::End),
        }
    }

    fn values_left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn here(&self) -> String {
        format!("byte {}", self.pos)
    }

    fn finish(self) -> Result<(), String> {
        match self.bytes.len().saturating_sub(self.pos) {
            0 => Ok(()),
            extra => Err(format!("{extra} bytes of unexpected data after the last element")),
        }
    }
}

/// Pieces of a byte slice between separators.
type Pieces<'a> = std::slice::Split<'a, u8, fn(&u8) -> bool>;

/// ASCII body values: one record per line, values separated by whitespace; blank lines are
/// skipped. Keeping records to their lines lets a missing or extra value be reported where it
/// happens instead of shifting every later record.
struct Ascii<'a> {
    lines: std::iter::Enumerate<Pieces<'a>>,
    words: Pieces<'a>,
    first_line: usize,
    line: usize,
    values_left: usize,
}

impl<'a> Ascii<'a> {
    fn new(body: &'a [u8], first_line: usize) -> Self {
        let newline: fn(&u8) -> bool = |&b| b == b'\n';
        Ascii {
            lines: body.split(newline).enumerate(),
            words: [].split(u8::is_ascii_whitespace),
            first_line,
            line: first_line,
            // Every value takes at least one byte and one separator.
            values_left: body.len().div_ceil(2),
        }
    }

    /// The next word of the current line.
    fn word(&mut self) -> Option<&'a [u8]> {
        self.words.find(|w| !w.is_empty())
    }

    /// Moves to the next line that is not blank; false at the end of the data.
    fn next_line(&mut self) -> bool {
        for (i, line) in self.lines.by_ref() {
            if !line.trim_ascii().is_empty() {
                self.line = self.first_line + i;
                self.words = line.split(u8::is_ascii_whitespace);
                return true;
            }
        }
        false
    }

    fn number<T: std::str::FromStr>(&mut self) -> Result<T, Stop> {
        let word = self.word().ok_or_else(|| Stop::Bad("the line ends inside the record".into()))?;
        let parsed = std::str::from_utf8(word).ok().and_then(|s| s.parse().ok());
        parsed.ok_or_else(|| Stop::Bad(format!("malformed number {}", quoted(word))))
    }
}

impl Records for Ascii<'_> {
    fn coord(&mut self, ty: Scalar) -> Result<f32, Stop> {
        // Parsing straight to f32 rounds once; going through f64 could round twice.
        match ty {
            Scalar::F32 => self.number(),
            Scalar::F64 => self.number::<f64>().map(|v| v as f32),
            _ => self.int(ty).map(|v| v as f32),
        }
    }

    fn int(&mut self, ty: Scalar) -> Result<i64, Stop> {
        let value = self.number::<i64>()?;
        let (min, max) = ty.range();
        if value < min || value > max {
            return Err(Stop::Bad(format!("{value} is out of range for type {}", ty.name())));
        }
        Ok(value)
    }

    fn skip(&mut self, ty: Scalar, n: u64) -> Result<(), Stop> {
        for _ in 0..n {
            if ty.is_integer() {
                self.int(ty)?;
            } else {
                self.number::<f64>()?;
            }
        }
        Ok(())
    }

    fn begin_record(&mut self) -> Result<(), Stop> {
        if self.next_line() { Ok(()) } else { Err(Stop::End) }
    }

    fn end_record(&mut self) -> Result<(), Stop> {
        match self.word() {
            Some(word) => Err(Stop::Bad(format!("extra value {} after the record", quoted(word)))),
            None => Ok(()),
        }
    }

    fn values_left(&self) -> usize {
        self.values_left
    }

    fn here(&self) -> String {
        format!("line {}", self.line)
    }

    fn finish(mut self) -> Result<(), String> {
        if self.next_line() {
            let line = self.line;
            Err(format!("line {line}: unexpected data after the last element"))
        } else {
            Ok(())
        }
    }
}
