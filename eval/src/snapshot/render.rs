//! Layout and rendering of one cycle ([`SnapshotScene`], plain data, no
//! I/O) into a [`Canvas`]:
//!
//! ```text
//! ┌──────────────────────────────────────────────────────────────┐
//! │ header: scene, gate, configuration, predicted loss, energy,  │
//! │ latency (wrapped to the width)                               │
//! │ camera_right: fused boxes        radar BEV: BEV branch boxes │
//! │ ┌───────────────────────────┐    ┌──────────────┐            │
//! │ │ right camera, fused boxes │    │ radar crop   │  (square,  │
//! │ │ coloured by source branch │    │ BEV boxes    │  camera    │
//! │ └───────────────────────────┘    └──────────────┘  height)   │
//! │ legend: branch colours, ground truth, multi-source boxes     │
//! └──────────────────────────────────────────────────────────────┘
//! ```
//!
//! A fused box with one source branch is outlined in that branch's colour;
//! one fused from several is outlined in dashes cycling through each
//! source's colour. Ground truth is dashed white (grey where VOC-difficult).
//! The radar panel is the square around the ego vehicle that holds every
//! drawn box (at least [`MIN_CROP_M`] wide), scaled to the camera's height.

use super::draw::{Canvas, Rgb, Stroke};
use ecofusion_drivers::font;
use ecofusion_service::fuse::BoxDet;
use ecofusion_types::calib::{self, RADAR_CENTRE_PX, RADAR_M_PER_PX, RADAR_SIZE_PX};
use ecofusion_types::{Branch, BranchSet, Detection, ObjectClass};

/// Space between blocks, pixels.
pub const GAP: usize = 8;
/// Font scale of the header, titles and legend.
pub const TEXT_SCALE: usize = 2;
/// Height of one text line at [`TEXT_SCALE`].
pub const LINE: usize = font::GLYPH_HEIGHT * TEXT_SCALE + 6;
/// The narrowest radar crop, metres.
pub const MIN_CROP_M: f64 = 60.0;
/// Margin around the drawn boxes in the radar crop, metres.
pub const CROP_MARGIN_M: f64 = 5.0;

const BACKGROUND: Rgb = [24, 24, 28];
const TEXT: Rgb = [235, 235, 235];
const DIM: Rgb = [130, 130, 130];
const TRUTH: Rgb = [255, 255, 255];
const TRUTH_DIFFICULT: Rgb = [150, 150, 150];

/// The colour of a branch's boxes (distinct for all seven, none grey).
///
/// ```
/// use ecofusion_eval::snapshot::render::branch_colour;
/// use ecofusion_types::Branch;
/// assert_ne!(branch_colour(Branch::Radar), branch_colour(Branch::Lidar));
/// ```
pub const fn branch_colour(b: Branch) -> Rgb {
    match b {
        Branch::Radar => [255, 128, 0],
        Branch::CameraLeft => [0, 220, 255],
        Branch::CameraRight => [60, 90, 255],
        Branch::Lidar => [0, 230, 60],
        Branch::CameraBoth => [200, 60, 255],
        Branch::CameraLidar => [255, 255, 0],
        Branch::RadarLidar => [255, 40, 120],
    }
}

/// A packed 8-bit image: RGB8 for the camera, Gray8 for the radar.
#[derive(Debug, Clone, Copy)]
pub struct Image<'a> {
    /// Pixels.
    pub width: usize,
    /// Pixels.
    pub height: usize,
    /// Bytes per row.
    pub stride: usize,
    /// The bytes.
    pub data: &'a [u8],
}

/// A ground-truth box in the right camera, pixels `[x1, y1, x2, y2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraTruth {
    /// The box.
    pub bbox: [f64; 4],
    /// VOC difficult (drawn grey).
    pub difficult: bool,
}

/// A ground-truth box in the radar grid: RADIATE `[x, y, w, h]` and rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevTruth {
    /// `[x, y, w, h]`, radar pixels.
    pub position: [f64; 4],
    /// Degrees.
    pub rotation_deg: f64,
    /// VOC difficult (drawn grey).
    pub difficult: bool,
}

/// Everything one snapshot shows.
#[derive(Debug, Clone)]
pub struct SnapshotScene<'a> {
    /// The right camera's image (RGB8), if the sequence has one.
    pub camera: Option<Image<'a>>,
    /// The radar's cartesian image (Gray8, 1152 x 1152), if any.
    pub radar: Option<Image<'a>>,
    /// Fused detections, right-camera pixels (672 x 376).
    pub detections: &'a [Detection],
    /// BEV branches' boxes, radar-grid pixels (1152 x 1152), axis-aligned.
    pub bev_boxes: Vec<(Branch, BoxDet)>,
    /// Right-camera ground truth.
    pub camera_truth: Vec<CameraTruth>,
    /// Radar ground truth.
    pub bev_truth: Vec<BevTruth>,
    /// Header items (wrapped between items).
    pub header: Vec<String>,
    /// The branches that ran (bright in the legend).
    pub ran: BranchSet,
    /// Boxes scoring below this are not drawn.
    pub min_score: f64,
}

/// A rectangle of the canvas, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Left.
    pub x: usize,
    /// Top.
    pub y: usize,
    /// Width.
    pub w: usize,
    /// Height.
    pub h: usize,
}

impl Rect {
    fn overlaps(&self, o: &Rect) -> bool {
        self.x < o.x + o.w && o.x < self.x + self.w && self.y < o.y + o.h && o.y < self.y + self.h
    }
    fn inside(&self, w: usize, h: usize) -> bool {
        self.x + self.w <= w && self.y + self.h <= h
    }
}

/// One legend entry: a stroke sample and its text.
#[derive(Debug, Clone, PartialEq)]
pub struct LegendItem {
    /// The sample line.
    pub stroke: Stroke,
    /// The text.
    pub text: String,
    /// The text's colour.
    pub colour: Rgb,
}

const SAMPLE_W: usize = 26;

impl LegendItem {
    fn width(&self) -> usize {
        SAMPLE_W + 6 + font::text_width(&self.text, TEXT_SCALE)
    }
}

/// Where everything goes.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Canvas width.
    pub width: usize,
    /// Canvas height.
    pub height: usize,
    /// The header's text lines (top-left at [`Layout::header`]).
    pub header_lines: Vec<String>,
    /// The header block.
    pub header: Rect,
    /// Title of the camera panel (one line).
    pub camera_title: Rect,
    /// Title of the radar panel.
    pub bev_title: Rect,
    /// The camera panel.
    pub camera: Rect,
    /// The radar panel (square, the camera panel's height).
    pub bev: Rect,
    /// The legend block.
    pub legend: Rect,
    /// Legend rows, each a list of (x offset, item).
    pub legend_rows: Vec<Vec<(usize, LegendItem)>>,
}

/// Wraps `items` (joined by three spaces) into lines of at most `max_chars`;
/// an item longer than a line gets a line of its own.
pub fn wrap(items: &[String], max_chars: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut cur = String::new();
    for it in items {
        let n = cur.chars().count();
        if n > 0 && n + 3 + it.chars().count() > max_chars {
            lines.push(std::mem::take(&mut cur));
        }
        if !cur.is_empty() {
            cur.push_str("   ");
        }
        cur.push_str(it);
    }
    if !cur.is_empty() {
        lines.push(cur);
    }
    lines
}

impl Layout {
    /// The layout for a camera image of `cam_w` x `cam_h`, the header
    /// `items` and the legend `legend`.
    pub fn new(cam_w: usize, cam_h: usize, items: &[String], legend: &[LegendItem]) -> Layout {
        let side = cam_h;
        let width = GAP + cam_w + GAP + side + GAP;
        let inner = width - 2 * GAP;
        let max_chars = (inner + 1) / (font::ADVANCE * TEXT_SCALE);
        let header_lines = wrap(items, max_chars.max(1));
        let header = Rect { x: GAP, y: GAP, w: inner, h: header_lines.len() * LINE };
        let title_y = header.y + header.h + GAP / 2;
        let camera_title = Rect { x: GAP, y: title_y, w: cam_w, h: LINE };
        let bev_title = Rect { x: 2 * GAP + cam_w, y: title_y, w: side, h: LINE };
        let camera = Rect { x: GAP, y: title_y + LINE, w: cam_w, h: cam_h };
        let bev = Rect { x: 2 * GAP + cam_w, y: camera.y, w: side, h: side };
        let mut legend_rows: Vec<Vec<(usize, LegendItem)>> = vec![Vec::new()];
        let mut x = 0;
        for it in legend {
            let w = it.width();
            if x > 0 && x + w > inner {
                legend_rows.push(Vec::new());
                x = 0;
            }
            legend_rows.last_mut().expect("a row").push((x, it.clone()));
            x += w + 3 * GAP;
        }
        legend_rows.retain(|r| !r.is_empty());
        let legend_r = Rect { x: GAP, y: camera.y + cam_h + GAP, w: inner, h: legend_rows.len() * LINE };
        let height = legend_r.y + legend_r.h + GAP;
        Layout {
            width,
            height,
            header_lines,
            header,
            camera_title,
            bev_title,
            camera,
            bev,
            legend: legend_r,
            legend_rows,
        }
    }

    /// The blocks, for checks: header, titles, panels, legend.
    pub fn blocks(&self) -> [Rect; 6] {
        [self.header, self.camera_title, self.bev_title, self.camera, self.bev, self.legend]
    }

    /// Whether no two blocks overlap and all lie inside the canvas.
    pub fn is_consistent(&self) -> bool {
        let b = self.blocks();
        b.iter().all(|r| r.inside(self.width, self.height))
            && (0..b.len()).all(|i| (i + 1..b.len()).all(|j| b[i].h == 0 || b[j].h == 0 || !b[i].overlaps(&b[j])))
    }
}

/// The square of the radar grid shown: `x0, y0` its top-left, `side` its
/// size, radar pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevCrop {
    /// Left, radar pixels.
    pub x0: f64,
    /// Top, radar pixels.
    pub y0: f64,
    /// Side, radar pixels.
    pub side: f64,
}

/// The smallest square of the radar grid, at least `min_side` and at most
/// the grid, holding the ego vehicle and every extent `[x1, y1, x2, y2]`
/// (radar pixels, clamped to the grid; non-finite ones ignored) with
/// `margin` around them.
///
/// ```
/// use ecofusion_eval::snapshot::render::bev_crop;
/// let c = bev_crop([], 300.0, 10.0);
/// assert_eq!((c.x0, c.y0, c.side), (426.0, 426.0, 300.0)); // centred on the radar at (576, 576)
/// ```
pub fn bev_crop(extents: impl IntoIterator<Item = [f64; 4]>, min_side: f64, margin: f64) -> BevCrop {
    let grid = RADAR_SIZE_PX as f64;
    let (mut x1, mut y1, mut x2, mut y2) = (RADAR_CENTRE_PX, RADAR_CENTRE_PX, RADAR_CENTRE_PX, RADAR_CENTRE_PX);
    for e in extents {
        if e.iter().any(|v| !v.is_finite()) {
            continue;
        }
        let c = e.map(|v| v.clamp(0.0, grid));
        x1 = x1.min(c[0].min(c[2]));
        x2 = x2.max(c[0].max(c[2]));
        y1 = y1.min(c[1].min(c[3]));
        y2 = y2.max(c[1].max(c[3]));
    }
    let side = ((x2 - x1).max(y2 - y1) + 2.0 * margin).max(min_side).min(grid);
    let (cx, cy) = ((x1 + x2) / 2.0, (y1 + y2) / 2.0);
    BevCrop { x0: (cx - side / 2.0).clamp(0.0, grid - side), y0: (cy - side / 2.0).clamp(0.0, grid - side), side }
}

/// What [`render`] drew.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// The image.
    pub canvas: Canvas,
    /// Its layout.
    pub layout: Layout,
    /// The radar crop shown.
    pub crop: BevCrop,
    /// Fused detections drawn (score at least the minimum).
    pub detections_drawn: usize,
    /// BEV branch boxes drawn.
    pub bev_boxes_drawn: usize,
    /// Ground-truth boxes drawn (camera and radar).
    pub truth_drawn: usize,
}

/// The legend: every branch (grey text where it did not run), ground
/// truth, and the multi-source outline.
pub fn legend(ran: BranchSet) -> Vec<LegendItem> {
    let mut v: Vec<LegendItem> = Branch::ALL
        .into_iter()
        .map(|b| LegendItem {
            stroke: Stroke::solid(branch_colour(b), 3),
            text: b.name().to_string(),
            colour: if ran.contains(b) { TEXT } else { DIM },
        })
        .collect();
    v.push(LegendItem { stroke: Stroke::dashed(TRUTH, 1, 4.0), text: "ground truth".into(), colour: TEXT });
    let multi: Vec<Rgb> = if ran.len() >= 2 {
        ran.iter().map(branch_colour).collect()
    } else {
        vec![branch_colour(Branch::CameraRight), branch_colour(Branch::Radar)]
    };
    v.push(LegendItem {
        stroke: Stroke::multi(&multi, 3, 5.0),
        text: "fused from several branches: dashes of each source's colour".into(),
        colour: TEXT,
    });
    v
}

fn class_name(label: u32) -> String {
    ObjectClass::try_from(label).map(|c| c.name().to_string()).unwrap_or_else(|_| format!("label {label}"))
}

fn camera_panel(s: &SnapshotScene<'_>, w: usize, h: usize, stats: &mut Rendered) -> Canvas {
    let mut c =
        s.camera.and_then(|i| Canvas::from_image(i.width, i.height, i.stride, 3, i.data)).unwrap_or_else(|| {
            let mut c = Canvas::new(w, h, [0, 0, 0]);
            c.text(GAP as i64, GAP as i64, "no camera_right frame", TEXT_SCALE, DIM, false);
            c
        });
    let (sx, sy) = (w as f64 / calib::CAMERA_WIDTH as f64, h as f64 / calib::CAMERA_HEIGHT as f64);
    for t in &s.camera_truth {
        let b = [t.bbox[0] * sx, t.bbox[1] * sy, t.bbox[2] * sx, t.bbox[3] * sy];
        c.rect(b, &Stroke::dashed(if t.difficult { TRUTH_DIFFICULT } else { TRUTH }, 1, 4.0));
        stats.truth_drawn += 1;
    }
    let mut dets: Vec<&Detection> =
        s.detections.iter().filter(|d| d.score.is_finite() && d.score as f64 >= s.min_score).collect();
    dets.sort_by(|a, b| a.score.total_cmp(&b.score)); // strongest drawn last, on top
    for d in &dets {
        let b = [d.x1 as f64 * sx, d.y1 as f64 * sy, d.x2 as f64 * sx, d.y2 as f64 * sy];
        let colours: Vec<Rgb> = BranchSet::from_bits(d.branch_mask).iter().map(branch_colour).collect();
        let stroke = match colours.len() {
            0 => Stroke::solid(DIM, 2),
            1 => Stroke::solid(colours[0], 2),
            _ => Stroke::multi(&colours, 2, 6.0),
        };
        c.rect(b, &stroke);
        // Label above the box (inside it at the top edge of the image), kept in the image.
        let text = format!("{} {:.2}", class_name(d.label), d.score);
        let tw = font::text_width(&text, 1) as i64;
        let th = font::GLYPH_HEIGHT as i64;
        let (bx, by) = (b[0].floor(), b[1].floor());
        if !(bx.is_finite() && by.is_finite()) {
            continue;
        }
        let x = (bx as i64).clamp(0, (w as i64 - tw - 2).max(0));
        let y = if by as i64 >= th + 3 { by as i64 - th - 3 } else { (by as i64).max(0) + 3 };
        c.fill_rect(x, y - 1, x + tw + 3, y + th + 2, [0, 0, 0], 0.65);
        let tc = if colours.len() == 1 { colours[0] } else { TEXT };
        c.text(x + 2, y + 1, &text, 1, tc, false);
    }
    stats.detections_drawn = dets.len();
    c
}

fn radar_lut() -> [u8; 256] {
    // A gamma lift: the radar's returns are dark on a darker floor.
    std::array::from_fn(|v| (255.0 * (v as f64 / 255.0).powf(0.6)).round() as u8)
}

fn bev_panel(s: &SnapshotScene<'_>, side: usize, stats: &mut Rendered) -> Canvas {
    let drawn: Vec<&(Branch, BoxDet)> =
        s.bev_boxes.iter().filter(|(_, d)| d.score.is_finite() && d.score >= s.min_score).collect();
    let extents = drawn.iter().map(|(_, d)| d.bbox).chain(s.bev_truth.iter().map(|t| {
        let c = calib::bev_box_corners(t.position, t.rotation_deg);
        let xs = c.map(|p| p[0]);
        let ys = c.map(|p| p[1]);
        [
            xs.iter().copied().fold(f64::INFINITY, f64::min),
            ys.iter().copied().fold(f64::INFINITY, f64::min),
            xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ]
    }));
    let crop = bev_crop(extents, MIN_CROP_M / RADAR_M_PER_PX, CROP_MARGIN_M / RADAR_M_PER_PX);
    stats.crop = crop;
    let scale = side as f64 / crop.side; // panel px per radar px
    let mut c = Canvas::new(side, side, [0, 0, 0]);
    match s.radar {
        Some(img) => {
            let lut = radar_lut();
            for py in 0..side {
                let sy0 = (crop.y0 + py as f64 / scale) as usize;
                let sy1 = ((crop.y0 + (py + 1) as f64 / scale) as usize).max(sy0 + 1).min(img.height);
                for px in 0..side {
                    let sx0 = (crop.x0 + px as f64 / scale) as usize;
                    let sx1 = ((crop.x0 + (px + 1) as f64 / scale) as usize).max(sx0 + 1).min(img.width);
                    // Max-pool where the crop is larger than the panel, nearest where smaller.
                    let mut m = 0u8;
                    for yy in sy0..sy1 {
                        let row = yy * img.stride;
                        for xx in sx0..sx1 {
                            m = m.max(img.data.get(row + xx).copied().unwrap_or(0));
                        }
                    }
                    let v = lut[m as usize];
                    c.put(px as i64, py as i64, [v, v, v]);
                }
            }
        }
        None => c.text(GAP as i64, GAP as i64, "no radar frame", TEXT_SCALE, DIM, false),
    }
    let to_panel = |p: [f64; 2]| [(p[0] - crop.x0) * scale, (p[1] - crop.y0) * scale];
    for t in &s.bev_truth {
        let pts = calib::bev_box_corners(t.position, t.rotation_deg).map(to_panel);
        c.polygon(&pts, &Stroke::dashed(if t.difficult { TRUTH_DIFFICULT } else { TRUTH }, 1, 3.0));
        stats.truth_drawn += 1;
    }
    let mut boxes = drawn.clone();
    boxes.sort_by(|a, b| a.1.score.total_cmp(&b.1.score));
    for (b, d) in boxes {
        let p1 = to_panel([d.bbox[0], d.bbox[1]]);
        let p2 = to_panel([d.bbox[2], d.bbox[3]]);
        c.rect([p1[0], p1[1], p2[0], p2[1]], &Stroke::solid(branch_colour(*b), 2));
    }
    stats.bev_boxes_drawn = drawn.len();
    // Ego vehicle: a triangle pointing forward (image up).
    let e = to_panel([RADAR_CENTRE_PX, RADAR_CENTRE_PX]);
    c.polygon(&[[e[0], e[1] - 7.0], [e[0] + 5.0, e[1] + 5.0], [e[0] - 5.0, e[1] + 5.0]], &Stroke::solid(TEXT, 1));
    // Scale bar.
    let metres = if crop.side * RADAR_M_PER_PX >= 80.0 { 20.0 } else { 10.0 };
    let len = metres / RADAR_M_PER_PX * scale;
    let y = side as f64 - 10.0;
    c.line([8.0, y], [8.0 + len, y], &Stroke::solid(TEXT, 2));
    c.text(12 + len as i64, side as i64 - 14, &format!("{metres:.0} m"), 1, TEXT, true);
    c
}

/// Renders `s`.
pub fn render(s: &SnapshotScene<'_>) -> Rendered {
    let (cw, ch) =
        s.camera.map(|i| (i.width, i.height)).unwrap_or((calib::CAMERA_WIDTH as usize, calib::CAMERA_HEIGHT as usize));
    let items = legend(s.ran);
    let layout = Layout::new(cw, ch, &s.header, &items);
    let mut out = Rendered {
        canvas: Canvas::new(layout.width, layout.height, BACKGROUND),
        layout: layout.clone(),
        crop: BevCrop { x0: 0.0, y0: 0.0, side: RADAR_SIZE_PX as f64 },
        detections_drawn: 0,
        bev_boxes_drawn: 0,
        truth_drawn: 0,
    };
    let cam = camera_panel(s, cw, ch, &mut out);
    let bev = bev_panel(s, layout.bev.w, &mut out);
    let canvas = &mut out.canvas;
    for (i, line) in layout.header_lines.iter().enumerate() {
        canvas.text(layout.header.x as i64, (layout.header.y + i * LINE) as i64, line, TEXT_SCALE, TEXT, false);
    }
    canvas.text(
        layout.camera_title.x as i64,
        layout.camera_title.y as i64,
        "camera_right: fused boxes",
        TEXT_SCALE,
        DIM,
        false,
    );
    let bev_title = format!("radar BEV {:.0} m: BEV branches", out.crop.side * RADAR_M_PER_PX);
    canvas.text(layout.bev_title.x as i64, layout.bev_title.y as i64, &bev_title, TEXT_SCALE, DIM, false);
    canvas.blit(&cam, layout.camera.x as i64, layout.camera.y as i64);
    canvas.blit(&bev, layout.bev.x as i64, layout.bev.y as i64);
    for (r, row) in layout.legend_rows.iter().enumerate() {
        let y = (layout.legend.y + r * LINE) as i64;
        for (dx, it) in row {
            let x = (layout.legend.x + dx) as i64;
            let mid = y as f64 + (font::GLYPH_HEIGHT * TEXT_SCALE) as f64 / 2.0;
            canvas.line([x as f64, mid], [(x + SAMPLE_W as i64 - 1) as f64, mid], &it.stroke);
            canvas.text(x + SAMPLE_W as i64 + 6, y, &it.text, TEXT_SCALE, it.colour, false);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(b: [f32; 4], score: f32, branches: &[Branch]) -> Detection {
        Detection {
            x1: b[0],
            y1: b[1],
            x2: b[2],
            y2: b[3],
            score,
            label: 1,
            branch_mask: branches.iter().copied().collect::<BranchSet>().bits(),
            reserved: 0,
        }
    }

    fn scene<'a>(cam: &'a [u8], radar: &'a [u8], dets: &'a [Detection]) -> SnapshotScene<'a> {
        SnapshotScene {
            camera: Some(Image { width: 672, height: 376, stride: 672 * 3, data: cam }),
            radar: Some(Image { width: 1152, height: 1152, stride: 1152, data: radar }),
            detections: dets,
            bev_boxes: vec![(Branch::Radar, BoxDet { bbox: [560.0, 460.0, 590.0, 500.0], score: 0.8, label: 1 })],
            camera_truth: vec![CameraTruth { bbox: [300.0, 200.0, 340.0, 240.0], difficult: false }],
            bev_truth: vec![BevTruth { position: [600.0, 400.0, 10.0, 26.0], rotation_deg: 0.0, difficult: false }],
            header: vec!["scene fog".into(), "gate attention".into()],
            ran: BranchSet::from_iter([Branch::Radar, Branch::CameraRight]),
            min_score: 0.3,
        }
    }

    fn count(c: &Canvas, r: Rect, colour: Rgb) -> usize {
        let mut n = 0;
        for y in r.y..r.y + r.h {
            for x in r.x..r.x + r.w {
                n += (c.pixel(x, y) == Some(colour)) as usize;
            }
        }
        n
    }

    #[test]
    fn branch_colours_are_distinct_and_not_grey() {
        for (i, a) in Branch::ALL.into_iter().enumerate() {
            let ca = branch_colour(a);
            let (lo, hi) = (*ca.iter().min().unwrap() as i32, *ca.iter().max().unwrap() as i32);
            assert!(hi - lo >= 150, "{a}: {ca:?} is too grey to tell from the ground truth");
            for b in Branch::ALL.into_iter().skip(i + 1) {
                let cb = branch_colour(b);
                let d: i32 = (0..3).map(|k| (ca[k] as i32 - cb[k] as i32).abs()).sum();
                assert!(d >= 100, "{a} {ca:?} and {b} {cb:?} are too close");
            }
        }
    }

    #[test]
    fn layout_panels_share_the_camera_height_and_never_overlap() {
        let items = legend(BranchSet::EMPTY);
        let l = Layout::new(672, 376, &["a".into(), "b".into()], &items);
        assert!(l.is_consistent(), "{l:?}");
        assert_eq!(l.camera.h, 376);
        assert_eq!((l.bev.w, l.bev.h), (376, 376));
        assert_eq!(l.camera.y, l.bev.y);
        assert_eq!(l.width, GAP + 672 + GAP + 376 + GAP);
        assert_eq!(l.header_lines, ["a   b"]);
        for row in &l.legend_rows {
            let (x, last) = row.last().unwrap();
            assert!(x + last.width() <= l.legend.w, "legend row overflows");
        }
        // A long header wraps into more lines and pushes the panels down.
        let long: Vec<String> = (0..30).map(|i| format!("item number {i}")).collect();
        let l2 = Layout::new(672, 376, &long, &items);
        assert!(l2.is_consistent());
        assert!(l2.header_lines.len() > 3);
        let max_chars = (l2.header.w + 1) / (font::ADVANCE * TEXT_SCALE);
        assert!(l2.header_lines.iter().all(|s| s.chars().count() <= max_chars));
        assert_eq!(l2.camera.y - l.camera.y, (l2.header_lines.len() - 1) * LINE);
        assert_eq!(l2.height - l.height, l2.camera.y - l.camera.y);
        // Another camera size.
        let l3 = Layout::new(320, 200, &long, &items);
        assert!(l3.is_consistent());
        assert_eq!(l3.bev.w, 200);
    }

    #[test]
    fn wrapping_keeps_items_whole() {
        let items: Vec<String> = ["aaaa", "bb", "cccccccc", "d"].map(String::from).to_vec();
        assert_eq!(wrap(&items, 9), ["aaaa   bb", "cccccccc", "d"]);
        assert_eq!(wrap(&items, 4), ["aaaa", "bb", "cccccccc", "d"]);
        assert!(wrap(&[], 10).is_empty());
    }

    #[test]
    fn crop_holds_ego_and_boxes_within_the_grid() {
        let min = 300.0;
        let c = bev_crop([[500.0, 100.0, 520.0, 130.0]], min, 20.0);
        assert!(c.x0 <= 500.0 && c.y0 <= 80.0 && c.x0 + c.side >= 576.0 && c.y0 + c.side >= 576.0, "{c:?}");
        assert!((c.side - (576.0 - 100.0 + 40.0)).abs() < 1e-9);
        // Beyond the grid and non-finite extents: the whole grid at most, NaN ignored.
        let c = bev_crop([[-1e9, -1e9, 1e9, 1e9], [f64::NAN, 0.0, 1.0, 1.0]], min, 20.0);
        assert_eq!((c.x0, c.y0, c.side), (0.0, 0.0, 1152.0));
        let c = bev_crop([[f64::NAN, 0.0, 1.0, 1.0]], min, 20.0);
        assert_eq!((c.x0, c.y0, c.side), (426.0, 426.0, 300.0));
        // Near an edge: shifted inside.
        let c = bev_crop([[1100.0, 560.0, 1150.0, 590.0]], min, 20.0);
        assert!(c.x0 + c.side <= 1152.0 + 1e-9 && c.x0 >= 0.0);
    }

    #[test]
    fn boxes_are_drawn_in_their_branch_colours_and_low_scores_are_not() {
        let cam = vec![90u8; 672 * 376 * 3];
        let radar = vec![0u8; 1152 * 1152];
        let dets = [
            det([100.0, 100.0, 200.0, 150.0], 0.9, &[Branch::CameraRight]),
            det([400.0, 120.0, 500.0, 200.0], 0.7, &[Branch::Radar, Branch::CameraRight]),
            det([10.0, 300.0, 60.0, 350.0], 0.1, &[Branch::CameraLeft]),
        ];
        let s = scene(&cam, &radar, &dets);
        let r = render(&s);
        assert_eq!((r.canvas.width(), r.canvas.height()), (r.layout.width, r.layout.height));
        assert_eq!(r.detections_drawn, 2);
        assert_eq!(r.bev_boxes_drawn, 1);
        assert_eq!(r.truth_drawn, 2);
        let (ox, oy) = (r.layout.camera.x, r.layout.camera.y);
        let cr = branch_colour(Branch::CameraRight);
        // Single source: the left edge of box 1 (x = 100, y 100..=150) is solid camera_right.
        for y in 100..=150 {
            assert_eq!(r.canvas.pixel(ox + 100, oy + y), Some(cr), "y {y}");
        }
        // Several sources: box 2's bottom edge holds both colours.
        let bottom = Rect { x: ox + 401, y: oy + 200, w: 98, h: 1 };
        assert!(count(&r.canvas, bottom, cr) > 20);
        assert!(count(&r.canvas, bottom, branch_colour(Branch::Radar)) > 20);
        // The low-scoring camera_left box is not drawn.
        let cl = Rect { x: ox, y: oy + 290, w: 80, h: 70 };
        assert_eq!(count(&r.canvas, cl, branch_colour(Branch::CameraLeft)), 0);
        // Ground truth dashed white.
        let gt = Rect { x: ox + 300, y: oy + 200, w: 41, h: 41 };
        assert!(count(&r.canvas, gt, TRUTH) > 40);
        // The BEV box in radar orange, inside the radar panel.
        assert!(count(&r.canvas, r.layout.bev, branch_colour(Branch::Radar)) > 50);
        assert!(count(&r.canvas, r.layout.bev, TRUTH) > 20);
        // The crop holds the BEV boxes.
        assert!(r.crop.y0 <= 400.0 && r.crop.x0 <= 560.0);
    }

    #[test]
    fn out_of_image_boxes_and_missing_frames_do_not_panic() {
        let dets = [
            det([-1e6, -1e6, 1e6, 1e6], 0.9, &[Branch::CameraRight]),
            det([f32::NAN, 0.0, 10.0, 10.0], 0.9, &[Branch::CameraLeft]),
            det([600.0, 360.0, 900.0, 900.0], 0.8, &[]),
            det([0.0, 0.0, 5.0, 5.0], f32::NAN, &[Branch::Lidar]),
        ];
        let mut s = scene(&[], &[], &dets);
        s.camera = None;
        s.radar = None;
        s.bev_boxes.push((Branch::Lidar, BoxDet { bbox: [-5e9, 3.0, f64::INFINITY, 7.0], score: 0.9, label: 2 }));
        let r = render(&s);
        assert_eq!(r.layout.camera.w, 672);
        assert_eq!(r.detections_drawn, 3);
        // A camera image shorter than its header says is treated as missing.
        let short = [0u8; 10];
        s.camera = Some(Image { width: 672, height: 376, stride: 2016, data: &short });
        let r2 = render(&s);
        assert_eq!(r2.canvas.width(), r.canvas.width());
    }
}
