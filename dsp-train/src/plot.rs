//! A small line-chart renderer for the training curve (`training.png`): axes, ticks with
//! numbers, one colour per restart, a legend. Rendering is pure (it returns PNG bytes); the
//! binary writes the file. Text uses a built-in 5x7 bitmap font, so no font file or system
//! library is needed.

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// A full-strength line in the restart's colour (e.g. the best-so-far reward).
    Solid,
    /// A lighter, thinner line (e.g. the quantile under the best-so-far).
    Faint,
    /// A square at each point, no line (e.g. the chosen member of a front).
    Points,
}

/// One line of the chart.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The text shown for the series in the legend.
    pub label: String,
    /// `(x, y)` in data units, joined in order by straight segments.
    pub points: Vec<(f64, f64)>,
    /// Picks the colour.
    pub restart: usize,
    /// How the line is drawn.
    pub style: Style,
}

const WIDTH: usize = 960;
const HEIGHT: usize = 540;
const LEFT: usize = 90;
const RIGHT: usize = 190;
const TOP: usize = 30;
const BOTTOM: usize = 60;

const PALETTE: [[u8; 3]; 6] =
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14], [23, 190, 207]];

struct Canvas {
    pixels: Vec<u8>,
}

impl Canvas {
    fn new() -> Canvas {
        Canvas { pixels: vec![255; WIDTH * HEIGHT * 3] }
    }

    fn set(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < WIDTH && (y as usize) < HEIGHT {
            let i = (y as usize * WIDTH + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&color);
        }
    }

    /// A filled 9x9 square centred on `(x, y)`.
    fn square(&mut self, (x, y): (i64, i64), color: [u8; 3]) {
        for dy in -4..=4 {
            for dx in -4..=4 {
                self.set(x + dx, y + dy, color);
            }
        }
    }

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), color: [u8; 3], thick: bool) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, color);
            if thick {
                self.set(x, y + 1, color);
                self.set(x + 1, y, color);
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text with its top-left corner at (x, y), 2x scaled glyphs.
    fn text(&mut self, x: i64, y: i64, text: &str, color: [u8; 3]) {
        for (k, c) in text.chars().enumerate() {
            let glyph = glyph(c);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0b10000 >> col) != 0 {
                        for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.set(x + (k as i64) * 12 + col * 2 + ox, y + row as i64 * 2 + oy, color);
                        }
                    }
                }
            }
        }
    }

    fn png(self) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, WIDTH as u32, HEIGHT as u32);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            // Writing into a Vec cannot fail.
            if let Ok(mut writer) = encoder.write_header() {
                let _ = writer.write_image_data(&self.pixels);
            }
        }
        out
    }
}

fn text_width(text: &str) -> i64 {
    text.chars().count() as i64 * 12
}

/// A tick step of 1, 2 or 5 times a power of ten giving about `target` intervals.
fn nice_step(span: f64, target: f64) -> f64 {
    let raw = (span / target).max(f64::MIN_POSITIVE);
    let magnitude = 10f64.powf(raw.log10().floor());
    let fraction = raw / magnitude;
    magnitude
        * if fraction < 1.5 {
            1.0
        } else if fraction < 3.5 {
            2.0
        } else if fraction < 7.5 {
            5.0
        } else {
            10.0
        }
}

fn tick_label(v: f64, step: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1}M", v / 1e6).replace(".0M", "M")
    } else if a >= 1e4 && step >= 1000.0 {
        format!("{:.0}k", v / 1e3)
    } else if step >= 1.0 {
        format!("{v:.0}")
    } else {
        let decimals = (-step.log10().floor()) as usize;
        format!("{v:.decimals$}")
    }
}

/// Renders the series as a PNG line chart.
pub fn line_chart(x_label: &str, y_label: &str, series: &[Series]) -> Vec<u8> {
    let mut canvas = Canvas::new();
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    x0 = x0.min(0.0);
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let pad = (y1 - y0) * 0.05;
    (y0, y1) = (y0 - pad, y1 + pad);
    let (pw, ph) = ((WIDTH - LEFT - RIGHT) as f64, (HEIGHT - TOP - BOTTOM) as f64);
    let px = |x: f64| LEFT as i64 + ((x - x0) / (x1 - x0) * pw).round() as i64;
    let py = |y: f64| TOP as i64 + ((y1 - y) / (y1 - y0) * ph).round() as i64;
    let axis = [60, 60, 60];
    let grid = [225, 225, 225];
    // Grid, ticks and labels.
    let ystep = nice_step(y1 - y0, 6.0);
    let mut y = (y0 / ystep).ceil() * ystep;
    while y <= y1 {
        canvas.line((LEFT as i64, py(y)), ((WIDTH - RIGHT) as i64, py(y)), grid, false);
        let label = tick_label(y, ystep);
        canvas.text(LEFT as i64 - 8 - text_width(&label), py(y) - 7, &label, axis);
        y += ystep;
    }
    let xstep = nice_step(x1 - x0, 6.0);
    let mut x = (x0 / xstep).ceil() * xstep;
    while x <= x1 {
        canvas.line((px(x), TOP as i64), (px(x), (HEIGHT - BOTTOM) as i64), grid, false);
        let label = tick_label(x, xstep);
        canvas.text(px(x) - text_width(&label) / 2, (HEIGHT - BOTTOM) as i64 + 8, &label, axis);
        x += xstep;
    }
    canvas.line((LEFT as i64, TOP as i64), (LEFT as i64, (HEIGHT - BOTTOM) as i64), axis, false);
    canvas.line(
        (LEFT as i64, (HEIGHT - BOTTOM) as i64),
        ((WIDTH - RIGHT) as i64, (HEIGHT - BOTTOM) as i64),
        axis,
        false,
    );
    canvas.text(LEFT as i64 + (pw as i64 - text_width(x_label)) / 2, HEIGHT as i64 - 26, x_label, axis);
    canvas.text(8, 2, y_label, axis);
    // Lines and legend.
    for (k, s) in series.iter().enumerate() {
        let base = PALETTE[s.restart % PALETTE.len()];
        let color = match s.style {
            Style::Solid | Style::Points => base,
            Style::Faint => base.map(|c| (c as u16 + 2 * 255).div_euclid(3) as u8),
        };
        let ly = TOP as i64 + 10 + k as i64 * 22;
        let lx = (WIDTH - RIGHT) as i64 + 14;
        if s.style == Style::Points {
            for &(x, y) in &s.points {
                canvas.square((px(x), py(y)), color);
            }
            canvas.square((lx + 12, ly + 7), color);
        } else {
            for w in s.points.windows(2) {
                canvas.line((px(w[0].0), py(w[0].1)), (px(w[1].0), py(w[1].1)), color, s.style == Style::Solid);
            }
            canvas.line((lx, ly + 7), (lx + 24, ly + 7), color, s.style == Style::Solid);
        }
        canvas.text(lx + 32, ly, &s.label, axis);
    }
    canvas.png()
}

/// 5x7 glyphs, one byte per row, high bit on the left.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e],
        '1' => [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e],
        '2' => [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f],
        '3' => [0x1f, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0e],
        '4' => [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02],
        '5' => [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e],
        '6' => [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e],
        '7' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e],
        '9' => [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0c, 0x0c],
        '-' => [0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1f, 0x04, 0x04, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1f],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '|' => [0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        'M' => [0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11],
        'a' => [0x00, 0x00, 0x0e, 0x01, 0x0f, 0x11, 0x0f],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1e],
        'c' => [0x00, 0x00, 0x0e, 0x10, 0x10, 0x11, 0x0e],
        'd' => [0x01, 0x01, 0x0d, 0x13, 0x11, 0x11, 0x0f],
        'e' => [0x00, 0x00, 0x0e, 0x11, 0x1f, 0x10, 0x0e],
        'f' => [0x06, 0x09, 0x08, 0x1c, 0x08, 0x08, 0x08],
        'g' => [0x00, 0x0f, 0x11, 0x11, 0x0f, 0x01, 0x0e],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0x00, 0x0c, 0x04, 0x04, 0x04, 0x0e],
        'j' => [0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0c],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0c, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e],
        'm' => [0x00, 0x00, 0x1a, 0x15, 0x15, 0x11, 0x11],
        'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0x00, 0x00, 0x0e, 0x11, 0x11, 0x11, 0x0e],
        'p' => [0x00, 0x00, 0x1e, 0x11, 0x1e, 0x10, 0x10],
        'q' => [0x00, 0x00, 0x0d, 0x13, 0x0f, 0x01, 0x01],
        'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0x00, 0x00, 0x0e, 0x10, 0x0e, 0x01, 0x1e],
        't' => [0x08, 0x08, 0x1c, 0x08, 0x08, 0x09, 0x06],
        'u' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0d],
        'v' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x0a, 0x04],
        'w' => [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0a],
        'x' => [0x00, 0x00, 0x11, 0x0a, 0x04, 0x0a, 0x11],
        'y' => [0x00, 0x00, 0x11, 0x11, 0x0f, 0x01, 0x0e],
        'z' => [0x00, 0x00, 0x1f, 0x02, 0x04, 0x08, 0x1f],
        _ => [0x00; 7],
    }
}

/// A map of a grid of initial conditions: green where `cells[row][column]` holds, red where it
/// does not (row 0 at the bottom), with the axes' ranges, a marker at `marker` and a legend.
pub fn grid_map(
    x: (&str, f64, f64),
    y: (&str, f64, f64),
    cells: &[Vec<bool>],
    marker: (f64, f64),
    legend: &str,
) -> Vec<u8> {
    let mut canvas = Canvas::new();
    let (pw, ph) = ((WIDTH - LEFT - RIGHT) as f64, (HEIGHT - TOP - BOTTOM) as f64);
    let px = |v: f64| LEFT as i64 + ((v - x.1) / (x.2 - x.1) * pw).round() as i64;
    let py = |v: f64| TOP as i64 + ((y.2 - v) / (y.2 - y.1) * ph).round() as i64;
    let rows = cells.len();
    for (row, line) in cells.iter().enumerate() {
        let cols = line.len();
        for (col, &ok) in line.iter().enumerate() {
            let color = if ok { [120, 200, 120] } else { [235, 140, 130] };
            let (x0, x1) =
                (x.1 + (x.2 - x.1) * col as f64 / cols as f64, x.1 + (x.2 - x.1) * (col + 1) as f64 / cols as f64);
            let (y0, y1) =
                (y.1 + (y.2 - y.1) * row as f64 / rows as f64, y.1 + (y.2 - y.1) * (row + 1) as f64 / rows as f64);
            for cy in py(y1)..py(y0) {
                for cx in px(x0)..px(x1) {
                    canvas.set(cx, cy, color);
                }
            }
        }
    }
    let axis = [60, 60, 60];
    canvas.line((LEFT as i64, TOP as i64), (LEFT as i64, (HEIGHT - BOTTOM) as i64), axis, false);
    canvas.line(
        (LEFT as i64, (HEIGHT - BOTTOM) as i64),
        ((WIDTH - RIGHT) as i64, (HEIGHT - BOTTOM) as i64),
        axis,
        false,
    );
    // The ranges' ends are exact values (+-pi, +-1.5): print them, not rounded ticks.
    let short = |v: f64| {
        let text = format!("{v:.3}");
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    for value in [x.1, x.2, (x.1 + x.2) / 2.0] {
        let label = short(value);
        canvas.text(px(value) - text_width(&label) / 2, (HEIGHT - BOTTOM) as i64 + 8, &label, axis);
    }
    for value in [y.1, y.2, (y.1 + y.2) / 2.0] {
        let label = short(value);
        canvas.text(LEFT as i64 - 8 - text_width(&label), py(value) - 7, &label, axis);
    }
    canvas.text(LEFT as i64 + (pw as i64 - text_width(x.0)) / 2, HEIGHT as i64 - 26, x.0, axis);
    canvas.text(8, 2, y.0, axis);
    let (mx, my) = (px(marker.0), py(marker.1));
    for d in -6..=6 {
        canvas.line((mx - 6, my + d), (mx + 6, my + d), [0, 0, 0], false);
    }
    let lx = (WIDTH - RIGHT) as i64 + 14;
    for (k, (color, text)) in [([120, 200, 120], "stabilized"), ([235, 140, 130], "not")].iter().enumerate() {
        let ly = TOP as i64 + 10 + k as i64 * 22;
        for d in 0..12 {
            canvas.line((lx, ly + d), (lx + 20, ly + d), *color, false);
        }
        canvas.text(lx + 28, ly, text, axis);
    }
    canvas.text(lx, TOP as i64 + 60, legend, axis);
    canvas.png()
}
