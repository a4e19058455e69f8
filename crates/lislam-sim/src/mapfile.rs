//! Worlds from ROS map_server maps (`map.yaml` + PGM), so a user can simulate their own
//! floor plan.

use crate::world::{RasterWorld, World};
use lislam_core::Point2;
use std::path::{Path, PathBuf};

/// Why a map could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum MapFileError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The YAML lacks a field or has a bad value.
    #[error("{path}: {message}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The image is not a PGM map_server can read.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// The fields of a map_server YAML that matter here.
#[derive(Debug, Clone, PartialEq)]
pub struct MapYaml {
    /// Image path, relative to the YAML's folder.
    pub image: String,
    /// Cell size (m).
    pub resolution: f64,
    /// Lower-left pixel's position (x, y) and yaw (must be 0 here).
    pub origin: [f64; 3],
    /// Whether black means free.
    pub negate: bool,
    /// Occupancy above which a pixel is an obstacle.
    pub occupied_thresh: f64,
}

/// Parses the flat `key: value` YAML that map_server writes.
pub fn parse_map_yaml(text: &str, path: &Path) -> Result<MapYaml, MapFileError> {
    let err = |message: String| MapFileError::Yaml {
        path: path.to_path_buf(),
        message,
    };
    let mut image = None;
    let mut resolution = None;
    let mut origin = None;
    let mut negate = false;
    let mut occupied = 0.65;
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some((k, v)) = line.split_once(':') else {
            continue;
        };
        let v = v.trim();
        let num = |v: &str| -> Result<f64, MapFileError> {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(format!("{}: expected a number, found {v:?}", k.trim())))
        };
        match k.trim() {
            "image" => image = Some(v.trim_matches(['"', '\'']).to_string()),
            "resolution" => resolution = Some(num(v)?),
            "origin" => {
                let inner = v.trim_start_matches('[').trim_end_matches(']');
                let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
                if parts.len() != 3 {
                    return Err(err(format!("origin: expected [x, y, yaw], found {v:?}")));
                }
                origin = Some([num(parts[0])?, num(parts[1])?, num(parts[2])?]);
            }
            "negate" => negate = v == "1" || v.eq_ignore_ascii_case("true"),
            "occupied_thresh" => occupied = num(v)?,
            _ => {}
        }
    }
    let image = image.ok_or_else(|| err("missing field `image`".into()))?;
    let resolution = resolution.ok_or_else(|| err("missing field `resolution`".into()))?;
    let origin = origin.ok_or_else(|| err("missing field `origin`".into()))?;
    if resolution <= 0.0 {
        return Err(err(format!(
            "resolution must be positive, found {resolution}"
        )));
    }
    if origin[2].abs() > 1e-9 {
        return Err(err("a rotated origin (yaw != 0) is not supported".into()));
    }
    Ok(MapYaml {
        image,
        resolution,
        origin,
        negate,
        occupied_thresh: occupied,
    })
}

/// Reads a binary (P5) or text (P2) 8-bit PGM: (width, height, pixels top row first).
pub fn read_pgm(bytes: &[u8], path: &Path) -> Result<(usize, usize, Vec<u8>), MapFileError> {
    let err = |message: &str| MapFileError::Image {
        path: path.to_path_buf(),
        message: message.to_string(),
    };
    let binary = match bytes.get(..2) {
        Some(b"P5") => true,
        Some(b"P2") => false,
        _ => {
            return Err(err(
                "not a PGM image (expected P5 or P2); map_server maps are PGM",
            ))
        }
    };
    // Header tokens, skipping comments.
    let mut pos = 2;
    let mut fields = Vec::new();
    while fields.len() < 3 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if bytes.get(pos) == Some(&b'#') {
            while pos < bytes.len() && bytes[pos] != b'\n' {
                pos += 1;
            }
            continue;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let tok = std::str::from_utf8(&bytes[start..pos]).map_err(|_| err("bad PGM header"))?;
        fields.push(tok.parse::<usize>().map_err(|_| err("bad PGM header"))?);
    }
    let (w, h, maxv) = (fields[0], fields[1], fields[2]);
    if w == 0 || h == 0 || w.saturating_mul(h) > 400_000_000 {
        return Err(err("implausible PGM size"));
    }
    if maxv == 0 || maxv > 255 {
        return Err(err("only 8-bit PGM maps are supported"));
    }
    let n = w * h;
    let pixels = if binary {
        let data = bytes
            .get(pos + 1..pos + 1 + n)
            .ok_or_else(|| err("PGM data is truncated"))?;
        data.to_vec()
    } else {
        let text = std::str::from_utf8(&bytes[pos..]).map_err(|_| err("bad P2 data"))?;
        let v: Result<Vec<u8>, _> = text
            .split_ascii_whitespace()
            .take(n)
            .map(str::parse::<u8>)
            .collect();
        let v = v.map_err(|_| err("bad P2 pixel"))?;
        if v.len() < n {
            return Err(err("PGM data is truncated"));
        }
        v
    };
    Ok((w, h, pixels))
}

/// Loads a map_server map as a raster world.
pub fn load_map_world(yaml_path: &Path) -> Result<World, MapFileError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| MapFileError::Io { path, source }
    };
    let text = std::fs::read_to_string(yaml_path).map_err(io(yaml_path))?;
    let y = parse_map_yaml(&text, yaml_path)?;
    let img = yaml_path.parent().unwrap_or(Path::new(".")).join(&y.image);
    let bytes = std::fs::read(&img).map_err(io(&img))?;
    let (w, h, px) = read_pgm(&bytes, &img)?;
    let mut occupied = vec![false; w * h];
    for row in 0..h {
        for col in 0..w {
            let p = f64::from(px[row * w + col]) / 255.0;
            let occ = if y.negate { p } else { 1.0 - p };
            // Row 0 of the image is the top; the raster's row 0 is the bottom.
            occupied[(h - 1 - row) * w + col] = occ > y.occupied_thresh;
        }
    }
    let mut world = World::new(&format!("map {}", yaml_path.display()));
    world.raster = Some(RasterWorld {
        width: w,
        height: h,
        resolution: y.resolution,
        origin: Point2::new(y.origin[0], y.origin[1]),
        occupied,
    });
    Ok(world)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_map_server_yaml() {
        let y = parse_map_yaml(
            "image: map.pgm\nmode: trinary\nresolution: 0.05\norigin: [-1.5, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
            Path::new("m.yaml"),
        )
        .unwrap();
        assert_eq!(y.image, "map.pgm");
        assert_eq!(y.origin, [-1.5, 2.0, 0.0]);
        let e =
            parse_map_yaml("image: a.pgm\norigin: [0, 0, 0]\n", Path::new("m.yaml")).unwrap_err();
        assert!(e.to_string().contains("resolution"), "{e}");
        let e = parse_map_yaml(
            "image: a.pgm\nresolution: x\norigin: [0,0,0]\n",
            Path::new("m.yaml"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("expected a number"), "{e}");
    }

    #[test]
    fn reads_pgm_and_rejects_other_images() {
        let mut p5 = b"P5\n# c\n3 2\n255\n".to_vec();
        p5.extend([0, 254, 205, 0, 0, 254]);
        let (w, h, px) = read_pgm(&p5, Path::new("a.pgm")).unwrap();
        assert_eq!((w, h), (3, 2));
        assert_eq!(px, vec![0, 254, 205, 0, 0, 254]);
        let (_, _, px) = read_pgm(b"P2 2 1 255 0 254", Path::new("b.pgm")).unwrap();
        assert_eq!(px, vec![0, 254]);
        assert!(read_pgm(b"\x89PNG....", Path::new("c.png")).is_err());
        assert!(read_pgm(b"P5 3 2 255\n\0\0", Path::new("d.pgm")).is_err());
        assert!(read_pgm(b"P7\nWIDTH 3", Path::new("e.pam")).is_err());
    }
}
