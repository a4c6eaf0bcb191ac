//! Trains the shipped bag-of-words vocabulary on synthetic frames: every 20th frame of
//! the simulator's default loop in the `room` world and of the corridor run (not the
//! loop-room or twin-rooms runs the tests evaluate loop closure on), FAST + BRIEF as the
//! SLAM extracts them, 12 branches × 3 levels.
//!
//! `cargo run --release -p viwo-slam --example train_vocabulary [-- OUT.bin] [--tum DIR]...
//! [--images DIR]... [--no-rendered]` (default: `slam/vocab/orb256_k12_l3.bin`).
//! `--tum DIR` adds every frame of a TUM RGB-D folder, `--images DIR` every JPEG and PNG
//! photograph in a folder (any size; `scripts/real-images.sh` fetches the photographs
//! of Debian's `opencv-doc`), to the rendered ones (`--no-rendered`: real ones only): a
//! vocabulary for real cameras, loaded with `[slam.loop_closure] vocabulary = "FILE"`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::Arc;

use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::features::{Descriptor, Extractor, FeatureConfig};
use viwo_slam::offline::FrameSource;
use viwo_slam::vocabulary::Vocabulary;

fn main() {
    let mut out = concat!(env!("CARGO_MANIFEST_DIR"), "/vocab/orb256_k12_l3.bin").to_string();
    let mut tum = Vec::new();
    let mut rendered = true;
    let mut images = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--tum" => tum.push(std::path::PathBuf::from(args.next().expect("--tum DIR"))),
            "--images" => images.push(std::path::PathBuf::from(args.next().expect("--images DIR"))),
            "--no-rendered" => rendered = false,
            o => out = o.to_string(),
        }
    }
    let mut docs = Vec::new();
    for dir in &tum {
        let mut ds = Dataset::open_tum(dir, &"tum-fr1".parse::<CameraPreset>().unwrap()).unwrap();
        add_docs(&mut ds, 1, &mut docs);
        eprintln!("{}: {} frames", dir.display(), ds.len());
    }
    for dir in &images {
        let before = docs.len();
        add_images(dir, &mut docs);
        eprintln!("{}: {} photographs", dir.display(), docs.len() - before);
    }
    let runs = if rendered {
        vec![ScriptedRun::DefaultLoop, ScriptedRun::Corridor]
    } else {
        Vec::new()
    };
    for run in runs {
        let motion: Arc<dyn Motion> = Arc::new(run.path());
        let mut frames = common::SimFrames::new(run.world(), motion.clone(), motion.period_s(), 99);
        add_docs(&mut frames, 20, &mut docs);
        eprintln!("{run}: {} frames", docs.len());
    }
    let n: usize = docs.iter().map(Vec::len).sum();
    let voc = Vocabulary::train(&docs, 12, 3, 5);
    let bytes = voc.to_bytes();
    std::fs::write(&out, &bytes).unwrap();
    println!(
        "{} images, {n} descriptors -> {} words, {} bytes written to {out}",
        docs.len(),
        voc.words(),
        bytes.len()
    );
}

/// The descriptors of every `step`-th frame of `src`, one document per frame, extracted
/// as the SLAM extracts them.
fn add_docs(src: &mut dyn FrameSource, step: usize, docs: &mut Vec<Vec<Descriptor>>) {
    let k = src.intrinsics();
    let mut ex = Extractor::new(
        FeatureConfig::default(),
        k.width as usize,
        k.height as usize,
    );
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let (mut kps, mut descs) = (Vec::new(), Vec::new());
    for i in (0..src.len()).step_by(step) {
        src.read(i, &mut rgb, &mut depth).unwrap();
        ex.extract(&rgb, &mut kps, &mut descs);
        docs.push(descs.clone());
    }
}

/// The descriptors of every JPEG and PNG image in `dir` (sorted by name; one document
/// per image, an extractor of the image's own size). Images that do not decode are
/// named and skipped.
fn add_images(dir: &std::path::Path, docs: &mut Vec<Vec<Descriptor>>) {
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase)
                    .as_deref(),
                Some("jpg" | "jpeg" | "png")
            )
        })
        .collect();
    paths.sort();
    let (mut kps, mut descs) = (Vec::new(), Vec::new());
    for p in paths {
        let (w, h, rgb) = match decode_rgb8(&p) {
            Ok(img) => img,
            Err(e) => {
                eprintln!("{}: skipped ({e})", p.display());
                continue;
            }
        };
        let mut ex = Extractor::new(FeatureConfig::default(), w, h);
        ex.extract(&rgb, &mut kps, &mut descs);
        if !descs.is_empty() {
            docs.push(descs.clone());
        }
    }
}

/// Decodes a JPEG or PNG file to (width, height, RGB8).
fn decode_rgb8(path: &std::path::Path) -> Result<(usize, usize, Vec<u8>), String> {
    let data = std::fs::read(path).map_err(|e| e.to_string())?;
    if data.starts_with(&[0xff, 0xd8]) {
        use zune_jpeg::zune_core::{
            bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions,
        };
        let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&data[..]), options);
        let rgb = dec.decode().map_err(|e| format!("{e:?}"))?;
        let (w, h) = dec.dimensions().ok_or("no dimensions")?;
        return Ok((w, h, rgb));
    }
    let mut dec = png::Decoder::new(std::io::Cursor::new(&data[..]));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut r = dec.read_info().map_err(|e| e.to_string())?;
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).map_err(|e| e.to_string())?;
    let (w, h) = (info.width as usize, info.height as usize);
    let px = &buf[..info.buffer_size()];
    let rgb = match info.color_type {
        png::ColorType::Rgb => px.to_vec(),
        png::ColorType::Rgba => px
            .chunks_exact(4)
            .flat_map(|c| [c[0], c[1], c[2]])
            .collect(),
        png::ColorType::Grayscale => px.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => px
            .chunks_exact(2)
            .flat_map(|c| [c[0], c[0], c[0]])
            .collect(),
        other => return Err(format!("PNG colour type {other:?}")),
    };
    Ok((w, h, rgb))
}
