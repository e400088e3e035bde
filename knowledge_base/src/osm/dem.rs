//! SRTM `.hgt` tiles: raw big-endian `i16` metres, 1201 × 1201 (3″) or 3601 × 3601 (1″), row 0
//! at the north edge, the file name giving the south-west corner (`N40W106.hgt`), −32768 void.

use super::{Bbox, OsmError};
use std::path::Path;

/// Most rows and columns of the grid written to the map (file size: 101² values ≈ 60 KB).
pub const MAX_GRID: usize = 101;

/// One SRTM tile.
#[derive(Debug, Clone)]
pub struct Hgt {
    /// South-west corner (integer degrees).
    pub south: f64,
    pub west: f64,
    /// Samples per side (1201 or 3601).
    pub size: usize,
    pub samples: Vec<i16>,
}

const VOID: i16 = -32768;

impl Hgt {
    pub fn read(path: &Path) -> Result<Hgt, OsmError> {
        let err = |message: String| OsmError::Dem {
            path: path.to_owned(),
            message,
        };
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        if ext.as_deref() != Some("hgt") {
            return Err(err(
                "only SRTM .hgt tiles are read (GeoTIFF is not supported yet)".into(),
            ));
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_ascii_uppercase())
            .unwrap_or_default();
        let (south, west) = parse_corner(&stem).ok_or_else(|| {
            err(format!(
                "the file name `{stem}` does not give the tile's corner (expected e.g. N40W106.hgt)"
            ))
        })?;
        let bytes = std::fs::read(path).map_err(|e| OsmError::Io {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let size = match bytes.len() {
            n if n == 1201 * 1201 * 2 => 1201,
            n if n == 3601 * 3601 * 2 => 3601,
            n => {
                return Err(err(format!(
                    "{n} bytes: an SRTM tile is 1201² or 3601² big-endian 16-bit samples"
                )));
            }
        };
        let samples = bytes
            .chunks_exact(2)
            .map(|b| i16::from_be_bytes([b[0], b[1]]))
            .collect();
        Ok(Hgt {
            south,
            west,
            size,
            samples,
        })
    }

    fn at(&self, row_from_north: usize, col: usize) -> Option<f64> {
        let v = self.samples[row_from_north * self.size + col];
        (v != VOID).then_some(v as f64)
    }

    /// Bilinear elevation at a point, `None` outside the tile or next to a void.
    pub fn elevation(&self, lat: f64, lon: f64) -> Option<f64> {
        let n = (self.size - 1) as f64;
        let fy = (self.south + 1.0 - lat) * n;
        let fx = (lon - self.west) * n;
        if !(0.0..=n).contains(&fx) || !(0.0..=n).contains(&fy) {
            return None;
        }
        let (r0, c0) = (
            (fy as usize).min(self.size - 2),
            (fx as usize).min(self.size - 2),
        );
        let (ty, tx) = (fy - r0 as f64, fx - c0 as f64);
        let top = self.at(r0, c0)? * (1.0 - tx) + self.at(r0, c0 + 1)? * tx;
        let bottom = self.at(r0 + 1, c0)? * (1.0 - tx) + self.at(r0 + 1, c0 + 1)? * tx;
        Some(top * (1.0 - ty) + bottom * ty)
    }

    /// Samples the tile onto a grid over the bbox at about the tile's own spacing (at most
    /// [`MAX_GRID`] per side): (rows, cols, row-major elevations, row 0 south).
    pub fn grid(&self, bbox: &Bbox, path: &Path) -> Result<(usize, usize, Vec<f64>), OsmError> {
        let covers = bbox.south >= self.south
            && bbox.north <= self.south + 1.0
            && bbox.west >= self.west
            && bbox.east <= self.west + 1.0;
        if !covers {
            return Err(OsmError::Dem {
                path: path.to_owned(),
                message: format!(
                    "the tile covers lat {}..{}, lon {}..{}, not the whole bbox {bbox}",
                    self.south,
                    self.south + 1.0,
                    self.west,
                    self.west + 1.0
                ),
            });
        }
        let step = 1.0 / (self.size - 1) as f64;
        let count = |span: f64| ((span / step).ceil() as usize + 1).clamp(2, MAX_GRID);
        let (rows, cols) = (count(bbox.north - bbox.south), count(bbox.east - bbox.west));
        let mut z = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            let lat = bbox.south + (bbox.north - bbox.south) * r as f64 / (rows - 1) as f64;
            for c in 0..cols {
                let lon = bbox.west + (bbox.east - bbox.west) * c as f64 / (cols - 1) as f64;
                let v = self.elevation(lat, lon).ok_or_else(|| OsmError::Dem {
                    path: path.to_owned(),
                    message: format!("void (no data) at {lat:.5}, {lon:.5}"),
                })?;
                z.push((v * 10.0).round() / 10.0);
            }
        }
        Ok((rows, cols, z))
    }
}

/// `N40W106` → (40, -106).
fn parse_corner(stem: &str) -> Option<(f64, f64)> {
    let b = stem.as_bytes();
    if b.len() != 7 {
        return None;
    }
    let lat: f64 = stem.get(1..3)?.parse().ok()?;
    let lon: f64 = stem.get(4..7)?.parse().ok()?;
    let lat = match b[0] {
        b'N' => lat,
        b'S' => -lat,
        _ => return None,
    };
    let lon = match b[3] {
        b'E' => lon,
        b'W' => -lon,
        _ => return None,
    };
    Some((lat, lon))
}
