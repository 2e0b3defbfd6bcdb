//! A tiny 5x8 bitmap font (5x7 cells and a descender row) for the labels of heatmap legends: digits, a few signs and the
//! lowercase letters the legends use.

use super::render::Image;

/// Glyph width and height in font pixels; characters advance by `WIDTH + 1`.
pub const WIDTH: u32 = 5;
pub const HEIGHT: u32 = 8;

/// The rows of a glyph, top first; bit 4 is the leftmost column. `None` for characters the
/// font lacks (they are drawn as blanks).
pub fn glyph(c: char) -> Option<[u8; 8]> {
    Some(match c {
        ' ' => [0b00000; 8],
        '0' => [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110, 0b00000],
        '1' => [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000],
        '2' => [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111, 0b00000],
        '3' => [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110, 0b00000],
        '4' => [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010, 0b00000],
        '5' => [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110, 0b00000],
        '6' => [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110, 0b00000],
        '7' => [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00000],
        '8' => [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110, 0b00000],
        '9' => [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100, 0b00000],
        '+' => [0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000, 0b00000],
        '-' => [0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000, 0b00000],
        '=' => [0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000],
        '.' => [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100, 0b00000],
        ',' => [0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b00100, 0b01000, 0b00000],
        ':' => [0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000, 0b00000],
        '(' => [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010, 0b00000],
        ')' => [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000, 0b00000],
        'a' => [0b00000, 0b00000, 0b01110, 0b00001, 0b01111, 0b10001, 0b01111, 0b00000],
        'd' => [0b00001, 0b00001, 0b01101, 0b10011, 0b10001, 0b10001, 0b01111, 0b00000],
        'e' => [0b00000, 0b00000, 0b01110, 0b10001, 0b11111, 0b10000, 0b01110, 0b00000],
        'g' => [0b00000, 0b00000, 0b01111, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110],
        'h' => [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0b00000],
        'i' => [0b00100, 0b00000, 0b01100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000],
        'l' => [0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000],
        'm' => [0b00000, 0b00000, 0b11010, 0b10101, 0b10101, 0b10001, 0b10001, 0b00000],
        'n' => [0b00000, 0b00000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0b00000],
        'o' => [0b00000, 0b00000, 0b01110, 0b10001, 0b10001, 0b10001, 0b01110, 0b00000],
        'p' => [0b00000, 0b00000, 0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000],
        'r' => [0b00000, 0b00000, 0b10110, 0b11001, 0b10000, 0b10000, 0b10000, 0b00000],
        's' => [0b00000, 0b00000, 0b01111, 0b10000, 0b01110, 0b00001, 0b11110, 0b00000],
        't' => [0b01000, 0b01000, 0b11100, 0b01000, 0b01000, 0b01001, 0b00110, 0b00000],
        'v' => [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00000],
        'x' => [0b00000, 0b00000, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b00000],
        _ => return None,
    })
}

/// Width in image pixels of `text` drawn at `scale` (image pixels per font pixel).
pub fn text_width(text: &str, scale: u32) -> u32 {
    let n = text.chars().count() as u32;
    (n * (WIDTH + 1)).saturating_sub(1) * scale
}

/// Draws `text` with its top-left corner at `(x, y)`, `scale` image pixels per font pixel;
/// parts outside the image are clipped.
pub fn draw_text(image: &mut Image, x: i64, y: i64, scale: u32, text: &str, colour: [u8; 3]) {
    let (width, height) = (image.width as i64, image.height as i64);
    for (k, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let left = x + (k as i64) * ((WIDTH + 1) * scale) as i64;
        for (row, bits) in rows.iter().enumerate() {
            for col in 0..WIDTH {
                if bits & (1 << (WIDTH - 1 - col)) == 0 {
                    continue;
                }
                for dy in 0..scale as i64 {
                    for dx in 0..scale as i64 {
                        let px = left + (col * scale) as i64 + dx;
                        let py = y + (row as i64) * scale as i64 + dy;
                        if (0..width).contains(&px) && (0..height).contains(&py) {
                            let at = (py * width + px) as usize * 3;
                            image.rgb[at..at + 3].copy_from_slice(&colour);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glyphs_fit_in_five_columns_and_digits_differ() {
        let digits: Vec<[u8; 8]> = ('0'..='9').map(|c| glyph(c).unwrap()).collect();
        for (i, a) in digits.iter().enumerate() {
            assert!(a.iter().any(|&r| r != 0), "digit {i} is blank");
            for b in &digits[i + 1..] {
                assert_ne!(a, b);
            }
        }
        for c in (' '..='~').filter_map(glyph) {
            assert!(c.iter().all(|&r| r < 1 << WIDTH));
        }
    }

    #[test]
    fn text_is_drawn_at_its_place_and_clipped() {
        let (w, h) = (40u32, 22u32);
        let mut image = Image { width: w, height: h, rgb: vec![0u8; (w * h * 3) as usize] };
        draw_text(&mut image, 2, 3, 2, "1", [255, 255, 255]);
        let lit: Vec<(u32, u32)> =
            (0..w * h).filter(|&i| image.rgb[i as usize * 3] == 255).map(|i| (i % w, i / w)).collect();
        assert!(!lit.is_empty());
        assert!(lit.iter().all(|&(x, y)| (2..12).contains(&x) && (3..19).contains(&y)), "{lit:?}");
        assert_eq!(text_width("12", 2), 22);
        // Off the edges: nothing drawn, nothing panics.
        draw_text(&mut image, -100, -100, 3, "0123", [1, 2, 3]);
        draw_text(&mut image, 35, 15, 3, "8888", [1, 2, 3]);
    }
}
