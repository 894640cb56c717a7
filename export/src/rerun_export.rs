//! An episode as a Rerun recording (`vrgps export --format rerun EPISODE`, cargo feature
//! `rerun`): the colour and depth images under the camera's pinhole, and in the camera's
//! 3D frame the object's points, the q1–q2 axis and p, on a `host` timeline (each frame's
//! mid-exposure host time).

use std::path::Path;

use rerun::{
    Color, DepthImage, EncodedImage, Image, LineStrips3D, Pinhole, Points3D, RecordingStream,
    ViewCoordinates,
};
use vrgps_protocol::ColourEncoding;
use vrgps_storage::stream_frames;

use crate::ExportError;
use crate::plan::SourceEpisode;
use crate::sample::{EpisodeContext, decode_frame, sample_picks};
use crate::split::Split;

/// Points logged per frame.
const POINTS: usize = 8192;

/// What [`episode_to_rrd`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RrdReport {
    /// Frames (colour and depth).
    pub frames: u64,
    /// Of them, frames with labels and an object mask (points, axis and p).
    pub labelled: u64,
}

fn rerun_error(e: impl std::fmt::Display) -> ExportError {
    ExportError::Rerun(e.to_string())
}

/// Writes the episode file at `path` (`episode` describes it) as a Rerun recording `out`.
pub fn episode_to_rrd(
    path: &Path,
    episode: SourceEpisode,
    out: &Path,
) -> Result<RrdReport, ExportError> {
    let rec = rerun::RecordingStreamBuilder::new("vrgps_episode")
        .recording_id(episode.id.clone())
        .save(out)
        .map_err(rerun_error)?;
    let report = write(&rec, path, episode)?;
    rec.flush_blocking().map_err(rerun_error)?;
    Ok(report)
}

fn write(
    rec: &RecordingStream,
    path: &Path,
    episode: SourceEpisode,
) -> Result<RrdReport, ExportError> {
    let mut frames = stream_frames(path)?;
    let mut ctx: Option<EpisodeContext> = None;
    let mut report = RrdReport::default();
    let log = |r: rerun::RecordingStreamResult<()>| r.map_err(rerun_error);
    while let Some(frame) = frames.next() {
        let frame = frame?;
        if ctx.is_none() {
            let camera = frames.camera().cloned().ok_or_else(|| ExportError::Episode {
                episode: episode.id.clone(),
                reason: "no camera description before its first frame".into(),
            })?;
            let c = &camera.colour;
            log(rec.log_static("camera", &ViewCoordinates::RIGHT_HAND_Y_DOWN()))?;
            log(rec.log_static(
                "camera/image",
                &Pinhole::from_focal_length_and_resolution(
                    [c.fx, c.fy],
                    [f32::from(c.width), f32::from(c.height)],
                )
                .with_principal_point([c.cx, c.cy]),
            ))?;
            ctx =
                Some(EpisodeContext::new(episode.clone(), Split::Train, camera, None).ok_or_else(
                    || ExportError::Episode {
                        episode: episode.id.clone(),
                        reason: "its camera cannot be modelled".into(),
                    },
                )?);
        }
        let Some(ctx) = ctx.as_ref() else { continue };
        rec.set_timestamp_nanos_since_epoch("host", frame.host_ns);
        let f = &frame.frame;
        let (w, h) = (u32::from(f.colour.width), u32::from(f.colour.height));
        match f.colour.encoding {
            ColourEncoding::Jpeg => log(rec.log(
                "camera/image/colour",
                &EncodedImage::from_file_contents(f.colour.data.to_vec()),
            ))?,
            ColourEncoding::Rgb8 => log(
                rec.log("camera/image/colour", &Image::from_rgb24(f.colour.data.to_vec(), [w, h]))
            )?,
        }
        let depth = DepthImage::from_gray16(
            f.depth.data.to_vec(),
            [u32::from(f.depth.width), u32::from(f.depth.height)],
        )
        .with_meter(1.0 / ctx.camera.depth_scale_m);
        log(rec.log("camera/image/depth", &depth))?;
        report.frames += 1;
        let Ok(d) = decode_frame(ctx, &frame, false) else { continue };
        let picks = sample_picks(d.inside.len(), POINTS.min(d.inside.len()), frame.index);
        let Ok((xyz, rgb)) = d.points(ctx, &picks) else { continue };
        let points: Vec<[f32; 3]> = xyz.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let colours: Vec<Color> =
            rgb.chunks_exact(3).map(|c| Color::from_rgb(c[0], c[1], c[2])).collect();
        log(rec.log(
            "camera/object",
            &Points3D::new(points).with_colors(colours).with_radii([0.002]),
        ))?;
        let [q1, q2] = d.gps.map(|v| v.map(|x| x as f32));
        let p = d.p.map(|v| v.map(|x| x as f32)).unwrap_or(q1);
        log(rec.log(
            "camera/axis",
            &LineStrips3D::new([[q1, q2]])
                .with_colors([Color::from_rgb(230, 40, 30)])
                .with_radii([0.004]),
        ))?;
        log(rec.log(
            "camera/gps",
            &Points3D::new([q1, q2, p])
                .with_colors([
                    Color::from_rgb(230, 40, 30),
                    Color::from_rgb(230, 40, 30),
                    Color::from_rgb(30, 220, 70),
                ])
                .with_radii([0.01]),
        ))?;
        report.labelled += 1;
    }
    Ok(report)
}
