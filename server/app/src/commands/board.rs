//! `digsight board --layout BOARD.toml --png OUT.png --svg OUT.svg [--dpi N]`: a printable
//! AprilTag grid board at true scale (layout format: [`crate::board_layout`]).
//!
//! PNG: 8-bit grey, every tag cell an exact block of whole pixels. When the dpi does not make a
//! cell a whole number of pixels the cell is rounded to the nearest whole number, and the output
//! states the size the board then prints at. The file's pHYs chunk carries the dpi (as pixels per
//! metre, PNG's unit), so a printer at "actual size" gets the scale right; the `image` crate's
//! encoder cannot write pHYs, so the chunk (with its CRC-32) is spliced in after IHDR here. The
//! 10 cm scale bar is drawn in the PNG too; the label is not (no font renderer), only in the SVG.
//!
//! SVG: millimetres (`width="…mm"`, `viewBox` in mm), a white background, one `<rect>` per
//! horizontal run of black cells, the optional label in the top margin and a 10 cm scale bar in
//! the bottom margin when they fit.
//!
//! Nothing is written unless everything is valid: both files are made in memory first, then
//! written to temporary files beside their targets and renamed into place.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use image::{GrayImage, ImageEncoder, Luma};

use crate::board_layout::BoardLayout;
use crate::cli::BoardArgs;

const MM_PER_INCH: f64 = 25.4;
/// Largest PNG made, pixels (a 1 GB-ish buffer is no printable board).
const MAX_PIXELS: u64 = 400_000_000;

/// A black rectangle: x, y, width, height in the drawing's unit.
type Rect = (f64, f64, f64, f64);

/// The board's black cells as horizontal runs, with a cell of `u`, a gap of `g` and a margin of
/// `m` (all in one unit; whole numbers for the PNG, millimetres for the SVG). Tags are laid as in
/// `MarkerBoard::tags`: row-major from the top-left, centre spacing = tag size + gap.
fn black_runs(layout: &BoardLayout, u: f64, g: f64, m: f64) -> anyhow::Result<Vec<Rect>> {
    let b = &layout.board;
    let total = b.family.total_width() as usize;
    let pitch = b.family.width_at_border() as f64 * u + g;
    let mut rects = Vec::new();
    for (k, &id) in b.ids.iter().enumerate() {
        let r = (k as u32 / b.cols) as f64;
        let c = (k as u32 % b.cols) as f64;
        let (x0, y0) = (m + c * pitch, m + r * pitch);
        let bitmap = b
            .family
            .bitmap(id)
            .with_context(|| format!("bitmap of {} id {id}", b.family))?;
        if bitmap.width != total || bitmap.cells.len() != total * total {
            bail!(
                "{} id {id}: the C library's bitmap is {} cells wide, expected {total}",
                b.family,
                bitmap.width
            );
        }
        for row in 0..total {
            let mut col = 0;
            while col < total {
                if bitmap.is_white(col, row) {
                    col += 1;
                    continue;
                }
                let start = col;
                while col < total && !bitmap.is_white(col, row) {
                    col += 1;
                }
                rects.push((
                    x0 + start as f64 * u,
                    y0 + row as f64 * u,
                    (col - start) as f64 * u,
                    u,
                ));
            }
        }
    }
    Ok(rects)
}

/// The 10 cm scale bar centred in the bottom margin of a `w`×`h` mm paper with margin `m` mm, as
/// black rectangles in mm, if it fits.
fn scale_bar(w: f64, h: f64, m: f64) -> Option<Vec<Rect>> {
    if w < 110.0 || m < 5.0 {
        return None;
    }
    let (x0, yc) = ((w - 100.0) / 2.0, h - m / 2.0);
    let mut r = vec![(x0, yc - 0.25, 100.0, 0.5)];
    for i in 0..=10 {
        let half = if i % 5 == 0 { 1.5 } else { 0.75 };
        let x = (x0 + 10.0 * i as f64 - 0.25).clamp(x0, x0 + 99.5);
        r.push((x, yc - half, 0.5, 2.0 * half));
    }
    Some(r)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

struct Svg {
    text: String,
    rects: usize,
    label: bool,
    scale_bar: bool,
}

fn svg(layout: &BoardLayout) -> anyhow::Result<Svg> {
    let (w, h) = layout.paper_size();
    let (w, h, m) = (w * 1e3, h * 1e3, layout.margin * 1e3);
    let runs = black_runs(layout, layout.cell() * 1e3, layout.board.gap * 1e3, m)?;
    let b = &layout.board;
    let mut s = String::new();
    writeln!(s, r#"<?xml version="1.0" encoding="UTF-8"?>"#)?;
    writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.4}mm" height="{h:.4}mm" viewBox="0 0 {w:.4} {h:.4}">"#
    )?;
    writeln!(
        s,
        "<title>{} {}x{} ids {}..={}, tag {:.3} mm, gap {:.3} mm (digsight board)</title>",
        b.family,
        b.rows,
        b.cols,
        layout.first_id,
        layout.last_id(),
        b.tag_size * 1e3,
        b.gap * 1e3
    )?;
    writeln!(
        s,
        r#"<rect x="0" y="0" width="{w:.4}" height="{h:.4}" fill="white"/>"#
    )?;
    writeln!(s, r#"<g fill="black" shape-rendering="crispEdges">"#)?;
    for (x, y, rw, rh) in &runs {
        writeln!(
            s,
            r#"<rect x="{x:.4}" y="{y:.4}" width="{rw:.4}" height="{rh:.4}"/>"#
        )?;
    }
    let bar = scale_bar(w, h, m);
    if let Some(bar) = &bar {
        for (x, y, rw, rh) in bar {
            writeln!(
                s,
                r#"<rect x="{x:.4}" y="{y:.4}" width="{rw:.4}" height="{rh:.4}"/>"#
            )?;
        }
    }
    writeln!(s, "</g>")?;
    if bar.is_some() && m >= 9.0 {
        writeln!(
            s,
            r#"<text x="{:.4}" y="{:.4}" font-family="sans-serif" font-size="2.5" text-anchor="middle">100 mm</text>"#,
            w / 2.0,
            h - m / 2.0 - 2.0
        )?;
    }
    let label = layout.label.as_ref().filter(|_| m >= 4.0);
    if let Some(label) = label {
        let f = (0.5 * m).min(5.0);
        let room = w - 2.0 * m;
        // Squeeze a label that would (at about 0.6 em a character) run off the paper.
        let fit = if label.chars().count() as f64 * 0.6 * f > room {
            format!(r#" textLength="{room:.4}" lengthAdjust="spacingAndGlyphs""#)
        } else {
            String::new()
        };
        writeln!(
            s,
            r#"<text x="{:.4}" y="{:.4}" font-family="sans-serif" font-size="{f:.4}" text-anchor="middle"{fit}>{}</text>"#,
            w / 2.0,
            m / 2.0 + 0.35 * f,
            xml_escape(label)
        )?;
    }
    writeln!(s, "</svg>")?;
    Ok(Svg {
        text: s,
        rects: runs.len() + bar.as_ref().map_or(0, Vec::len),
        label: label.is_some(),
        scale_bar: bar.is_some(),
    })
}

struct Png {
    bytes: Vec<u8>,
    width: u32,
    height: u32,
    cell_px: u32,
    gap_px: u32,
    margin_px: u32,
    px_per_m: u32,
    scale_bar: bool,
}

/// The board at `dpi` with whole-pixel cells, as PNG bytes with a pHYs chunk.
fn png(layout: &BoardLayout, dpi: u32) -> anyhow::Result<Png> {
    let b = &layout.board;
    let px_per_mm = dpi as f64 / MM_PER_INCH;
    let cell_px = (layout.cell() * 1e3 * px_per_mm).round();
    if cell_px < 1.0 {
        bail!(
            "--dpi {dpi}: a tag cell of {:.3} mm would be less than one pixel",
            layout.cell() * 1e3
        );
    }
    let gap_px = (b.gap * 1e3 * px_per_mm).round();
    let margin_px = (layout.margin * 1e3 * px_per_mm).round();
    let (total, wab) = (
        b.family.total_width() as f64,
        b.family.width_at_border() as f64,
    );
    let pitch_px = wab * cell_px + gap_px;
    let width = 2.0 * margin_px + (b.cols - 1) as f64 * pitch_px + total * cell_px;
    let height = 2.0 * margin_px + (b.rows - 1) as f64 * pitch_px + total * cell_px;
    if width * height > MAX_PIXELS as f64 {
        bail!("--dpi {dpi}: the PNG would be {width}x{height} px, more than {MAX_PIXELS} pixels");
    }
    let (width, height) = (width as u32, height as u32);
    let mut img = GrayImage::from_pixel(width, height, Luma([255]));
    let fill = |img: &mut GrayImage, (x, y, w, h): Rect| {
        for yy in y as u32..(y + h) as u32 {
            for xx in x as u32..(x + w) as u32 {
                img.put_pixel(xx, yy, Luma([0]));
            }
        }
    };
    for r in black_runs(layout, cell_px, gap_px, margin_px)? {
        fill(&mut img, r);
    }
    // The scale bar, placed in mm on the PNG's own paper and rounded to pixels.
    let mm = |v: f64| v / px_per_mm;
    let bar = scale_bar(mm(width as f64), mm(height as f64), mm(margin_px));
    if let Some(bar) = &bar {
        for &(x, y, w, h) in bar {
            let (x0, y0) = ((x * px_per_mm).round(), (y * px_per_mm).round());
            let x1 = ((x + w) * px_per_mm)
                .round()
                .max(x0 + 1.0)
                .min(width as f64);
            let y1 = ((y + h) * px_per_mm)
                .round()
                .max(y0 + 1.0)
                .min(height as f64);
            fill(&mut img, (x0, y0, x1 - x0, y1 - y0));
        }
    }
    let mut encoded = Vec::new();
    image::codecs::png::PngEncoder::new(&mut encoded)
        .write_image(img.as_raw(), width, height, image::ExtendedColorType::L8)
        .context("encoding the PNG")?;
    let px_per_m = (dpi as f64 / (MM_PER_INCH * 1e-3)).round() as u32;
    let bytes = with_phys(&encoded, px_per_m)?;
    Ok(Png {
        bytes,
        width,
        height,
        cell_px: cell_px as u32,
        gap_px: gap_px as u32,
        margin_px: margin_px as u32,
        px_per_m,
        scale_bar: bar.is_some(),
    })
}

/// The PNG with a pHYs chunk (`px_per_m` both ways, unit metre) right after IHDR, replacing any.
fn with_phys(png: &[u8], px_per_m: u32) -> anyhow::Result<Vec<u8>> {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !png.starts_with(SIGNATURE) {
        bail!("the PNG encoder's output has no PNG signature");
    }
    let mut out = SIGNATURE.to_vec();
    let mut at = SIGNATURE.len();
    while at + 12 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into()?) as usize;
        let end = at + 12 + len;
        if end > png.len() {
            bail!("the PNG encoder's output has a truncated chunk");
        }
        let kind = &png[at + 4..at + 8];
        if kind != b"pHYs" {
            out.extend_from_slice(&png[at..end]);
        }
        if kind == b"IHDR" {
            let mut chunk = b"pHYs".to_vec();
            chunk.extend_from_slice(&px_per_m.to_be_bytes());
            chunk.extend_from_slice(&px_per_m.to_be_bytes());
            chunk.push(1); // unit: metre
            out.extend_from_slice(&9u32.to_be_bytes());
            out.extend_from_slice(&chunk);
            out.extend_from_slice(&crc32fast::hash(&chunk).to_be_bytes());
        }
        at = end;
    }
    Ok(out)
}

/// Writes all files or none: each to a temporary file beside its target, then renamed.
fn write_all(files: &[(&Path, &[u8])]) -> anyhow::Result<()> {
    let mut temps: Vec<(PathBuf, &Path)> = Vec::new();
    let cleanup = |temps: &[(PathBuf, &Path)]| {
        for (t, _) in temps {
            let _ = std::fs::remove_file(t);
        }
    };
    for &(path, bytes) in files {
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(format!(".tmp-{}", std::process::id()));
        let temp = path.with_file_name(name);
        if let Err(e) = std::fs::write(&temp, bytes) {
            let _ = std::fs::remove_file(&temp);
            cleanup(&temps);
            return Err(e).with_context(|| format!("cannot write {}", path.display()));
        }
        temps.push((temp, path));
    }
    for (i, (temp, path)) in temps.iter().enumerate() {
        if let Err(e) = std::fs::rename(temp, path) {
            cleanup(&temps[i..]);
            return Err(e).with_context(|| format!("cannot write {}", path.display()));
        }
    }
    Ok(())
}

pub fn run(args: &BoardArgs) -> anyhow::Result<()> {
    if args.png.is_none() && args.svg.is_none() {
        bail!("nothing to write: give --png OUT.png and/or --svg OUT.svg");
    }
    if let (Some(p), Some(s)) = (&args.png, &args.svg)
        && p == s
    {
        bail!("--png and --svg are the same file {}", p.display());
    }
    let layout = BoardLayout::load(&args.layout)?;
    let b = &layout.board;
    let png = args
        .png
        .as_ref()
        .map(|_| png(&layout, args.dpi))
        .transpose()?;
    let svg = args.svg.as_ref().map(|_| svg(&layout)).transpose()?;
    let mut files: Vec<(&Path, &[u8])> = Vec::new();
    if let (Some(path), Some(p)) = (&args.png, &png) {
        files.push((path, &p.bytes));
    }
    if let (Some(path), Some(s)) = (&args.svg, &svg) {
        files.push((path, s.text.as_bytes()));
    }
    write_all(&files)?;

    let (w, h) = layout.paper_size();
    println!(
        "board {}: {} {}x{}, ids {}..={} row-major from the top-left",
        layout.path.display(),
        b.family,
        b.rows,
        b.cols,
        layout.first_id,
        layout.last_id()
    );
    println!(
        "  tag {:.3} mm (black square; cell {:.4} mm, {} of the {}-cell bitmap), gap {:.3} mm, \
         pitch {:.3} mm, margin {:.3} mm",
        b.tag_size * 1e3,
        layout.cell() * 1e3,
        b.family.width_at_border(),
        b.family.total_width(),
        b.gap * 1e3,
        b.pitch() * 1e3,
        layout.margin * 1e3
    );
    println!("  paper {:.3} x {:.3} mm", w * 1e3, h * 1e3);
    if let (Some(path), Some(p)) = (&args.png, &png) {
        let mm = |px: u32| px as f64 * MM_PER_INCH / args.dpi as f64;
        let tag_px = p.cell_px * b.family.width_at_border();
        let exact = (layout.cell() * 1e3 * args.dpi as f64 / MM_PER_INCH).fract() < 1e-6
            || (layout.cell() * 1e3 * args.dpi as f64 / MM_PER_INCH).fract() > 1.0 - 1e-6;
        println!(
            "wrote {}: {} x {} px, 8-bit grey, {} dpi (pHYs {} px/m); cell {} px, tag {} px, \
             gap {} px, margin {} px{}",
            path.display(),
            p.width,
            p.height,
            args.dpi,
            p.px_per_m,
            p.cell_px,
            tag_px,
            p.gap_px,
            p.margin_px,
            if p.scale_bar {
                ", 10 cm scale bar"
            } else {
                ", no scale bar (needs a 110 mm wide paper and a 5 mm margin)"
            }
        );
        if exact {
            println!("  cells are whole pixels at {} dpi: true scale", args.dpi);
        } else {
            println!(
                "  cells rounded to whole pixels: printed at {} dpi the tag is {:.3} mm ({:+.2} %), \
                 pitch {:.3} mm, paper {:.3} x {:.3} mm",
                args.dpi,
                mm(tag_px),
                (mm(tag_px) / (b.tag_size * 1e3) - 1.0) * 100.0,
                mm(tag_px + p.gap_px),
                mm(p.width),
                mm(p.height)
            );
        }
    }
    if let (Some(path), Some(s)) = (&args.svg, &svg) {
        println!(
            "wrote {}: {:.3} x {:.3} mm true scale, {} rects{}{}",
            path.display(),
            w * 1e3,
            h * 1e3,
            s.rects,
            if s.scale_bar {
                ", 10 cm scale bar"
            } else {
                ", no scale bar (needs a 110 mm wide paper and a 5 mm margin)"
            },
            match (&layout.label, s.label) {
                (Some(_), true) => ", label",
                (Some(_), false) => ", label left out (needs a 4 mm margin)",
                (None, _) => "",
            }
        );
    }
    Ok(())
}
