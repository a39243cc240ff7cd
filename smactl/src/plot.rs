//! PNG plots with plotters' pure-Rust bitmap backend. Text needs a TrueType font, which is
//! read from the system (Debian: fonts-dejavu-core) rather than linked through fontconfig,
//! so the build needs no C library.

use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Where fonts are looked for, in order.
const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

fn find_font() -> Option<Vec<u8>> {
    if let Ok(p) = std::env::var("SMA_FONT") {
        return std::fs::read(p).ok();
    }
    for c in FONT_CANDIDATES {
        if let Ok(b) = std::fs::read(c) {
            return Some(b);
        }
    }
    // any .ttf under /usr/share/fonts
    fn walk(d: &Path, depth: usize) -> Option<Vec<u8>> {
        if depth > 4 {
            return None;
        }
        for e in std::fs::read_dir(d).ok()?.flatten() {
            let p = e.path();
            if p.is_dir() {
                if let Some(b) = walk(&p, depth + 1) {
                    return Some(b);
                }
            } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("ttf")) {
                if let Ok(b) = std::fs::read(&p) {
                    return Some(b);
                }
            }
        }
        None
    }
    walk(Path::new("/usr/share/fonts"), 0)
}

/// Register the font plotters draws text with (once per process).
pub fn ensure_font() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let bytes = find_font().ok_or_else(|| {
            "no TrueType font for plot labels: install one (Debian: apt-get install fonts-dejavu-core) or set SMA_FONT=/path/to/font.ttf"
                .to_string()
        })?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "the font found is not a valid TrueType font".to_string())
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// Colours for series, in order.
pub const SERIES: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(90, 90, 90),
];

/// One named line of points.
pub struct Line<'a> {
    /// Legend label.
    pub label: &'a str,
    /// (x, y) points.
    pub points: &'a [(f64, f64)],
}

/// Axes of a line chart.
pub struct Axes<'a> {
    /// Title above the chart.
    pub title: &'a str,
    /// x label.
    pub x_label: &'a str,
    /// y label.
    pub y_label: &'a str,
    /// x range.
    pub x: (f64, f64),
    /// y range.
    pub y: (f64, f64),
    /// log10 x axis.
    pub log_x: bool,
    /// log10 y axis.
    pub log_y: bool,
}

/// A line chart of `lines` written to `path` (PNG, `w` x `h` pixels).
pub fn line_chart(path: &Path, w: u32, h: u32, axes: &Axes, lines: &[Line]) -> anyhow::Result<()> {
    ensure_font()?;
    let mut buf = rgb_buffer(w, h);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        draw_lines(&root, axes, lines).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        root.present().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    write_png(path, &buf, w, h)
}

/// A `w` x `h` RGB canvas for plotters' `BitMapBackend::with_buffer`.
pub fn rgb_buffer(w: u32, h: u32) -> Vec<u8> {
    vec![255; w as usize * h as usize * 3]
}

/// Write an RGB canvas as an 8-bit PNG. Encoded here rather than through plotters' image
/// encoder: the `image` crate behind it is 16 s of a 2-core build for one file format.
pub fn write_png(path: &Path, rgb: &[u8], w: u32, h: u32) -> anyhow::Result<()> {
    let named = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    let f = std::fs::File::create(path).map_err(|e| named(&e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    // a filter chosen per row: plots are mostly flat colour, and this halves their files
    enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut wr = enc.write_header().map_err(|e| named(&e))?;
    wr.write_image_data(rgb).map_err(|e| named(&e))?;
    wr.finish().map_err(|e| named(&e))
}

/// Draw a line chart into a drawing area (for multi-panel figures).
pub fn draw_lines<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, axes: &Axes, lines: &[Line]) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let mut b = ChartBuilder::on(area);
    b.caption(axes.title, ("sans-serif", 18)).margin(12).x_label_area_size(40).y_label_area_size(60);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart.configure_mesh().x_desc(axes.x_label).y_desc(axes.y_label).label_style(("sans-serif", 13)).draw().map_err(e)?;
            for (i, l) in lines.iter().enumerate() {
                let c = SERIES[i % SERIES.len()];
                let pts = l.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite());
                let series = chart.draw_series(LineSeries::new(pts, c.stroke_width(2))).map_err(e)?;
                // an unlabelled line (e.g. one that only keeps a colour slot) gets no legend entry
                if !l.label.is_empty() {
                    series.label(l.label).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
                }
            }
            if lines.iter().any(|l| !l.label.is_empty()) {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 13))
                    .draw()
                    .map_err(e)?;
            }
        }};
    }
    let (x0, x1) = axes.x;
    let (y0, y1) = axes.y;
    match (axes.log_x, axes.log_y) {
        (true, true) => draw!(b.build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale()).map_err(e)?),
        (true, false) => draw!(b.build_cartesian_2d((x0..x1).log_scale(), y0..y1).map_err(e)?),
        (false, true) => draw!(b.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(e)?),
        (false, false) => draw!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?),
    }
    Ok(())
}
