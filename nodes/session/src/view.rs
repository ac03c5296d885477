//! Renders in a view: through the water, or water-free through a fitted water where there is
//! one. The session, nerf_node and `uwrecon render` render through [`render_in_view`].

use nalgebra::Isometry3;
use uw_msgs::Intrinsics;
use uw_nerf::{MediumView, NerfError, Rendered, Trainer};
use uw_water::fit::WaterFit;
use uw_water::restore::{Restore, RestoreOptions};

/// A render in a view ([`render_in_view`]).
#[derive(Debug)]
pub struct ViewRender {
    /// The render (water-free through a fit: the restored colors, the depth of the render).
    pub rendered: Rendered,
    /// Each pixel's confidence (255: fully restored) when the render went through a fit.
    pub confidence: Option<Vec<u8>>,
    /// Why a render through a fit fell back to the object field's color.
    pub fallback: Option<String>,
}

/// A render of `trainer` in `view`: water-free renders go through `fit` when there is one (the
/// render through the NeRF's water with that water taken out, as a restored frame is), else
/// show the object field's own color.
pub fn render_in_view(
    trainer: &mut Trainer,
    fit: Option<&WaterFit>,
    options: &RestoreOptions,
    view: MediumView,
    pose: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    scale: f64,
) -> Result<ViewRender, NerfError> {
    let Some(fit) = fit else {
        let rendered = trainer.render_scaled(pose, intrinsics, scale, view)?;
        return Ok(ViewRender { rendered, confidence: None, fallback: None });
    };
    let mut rendered = trainer.render_scaled(pose, intrinsics, scale, MediumView::WithWater)?;
    match trainer.water_free(&rendered, fit, options) {
        Ok(free) => {
            for (px, rgb) in rendered.rgb.iter_mut().zip(free.rgb.chunks_exact(3)) {
                *px = [0, 1, 2].map(|c| f32::from(rgb[c]) / 255.0);
            }
            Ok(ViewRender { rendered, confidence: Some(free.confidence), fallback: None })
        }
        Err(e) => {
            let rendered = trainer.render_scaled(pose, intrinsics, scale, MediumView::WaterFree)?;
            Ok(ViewRender { rendered, confidence: None, fallback: Some(e.to_string()) })
        }
    }
}
