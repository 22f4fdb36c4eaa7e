//! `--site FILE` (and the plain rectangle of `--field-width-m`/`--field-height-m`), shared by
//! `fleet coordinator`, `sim`, `demo` and `record`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use site::Site;

/// Where the robots drive.
#[derive(Debug, Clone, clap::Args)]
pub struct SiteArgs {
    /// The site: a site file (YAML: bounds, obstacle polygons, keepout and speed zones,
    /// optionally over a map) or a ROS `map_server`/Nav2 map YAML as it is (told apart by
    /// their keys). Default: the empty VEX field (3.66 m square).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["field_width_m", "field_height_m"])]
    pub site: Option<PathBuf>,
    /// Without `--site`: an empty walled field this wide (floor X), m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub field_width_m: Option<f64>,
    /// Without `--site`: an empty walled field this high (floor Y), m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub field_height_m: Option<f64>,
}

impl SiteArgs {
    /// The site file's site, or the rectangle, or `default` (the VEX field unless the caller
    /// wants a larger square).
    pub fn load_or(
        &self,
        default: impl FnOnce() -> anyhow::Result<Site>,
    ) -> anyhow::Result<Arc<Site>> {
        if let Some(path) = &self.site {
            let site = site::load(path).with_context(|| format!("--site {}", path.display()))?;
            return Ok(Arc::new(site));
        }
        match (self.field_width_m, self.field_height_m) {
            (None, None) => Ok(Arc::new(default()?)),
            (width, height) => {
                let vex = site::VEX_FIELD_M;
                let (width_m, height_m) = (width.unwrap_or(vex), height.unwrap_or(vex));
                rectangle(width_m, height_m).map(Arc::new)
            }
        }
    }

    /// As [`SiteArgs::load_or`], with the VEX field as the default.
    pub fn load(&self) -> anyhow::Result<Arc<Site>> {
        self.load_or(|| Ok(Site::vex_field()))
    }

    /// Whether a site file or field size was given (the demo sizes its own field otherwise).
    pub fn given(&self) -> bool {
        self.site.is_some() || self.field_width_m.is_some() || self.field_height_m.is_some()
    }
}

/// The empty walled field `width_m` × `height_m`: finite positive extents.
pub fn rectangle(width_m: f64, height_m: f64) -> anyhow::Result<Site> {
    if !(width_m.is_finite() && width_m > 0.0 && height_m.is_finite() && height_m > 0.0) {
        anyhow::bail!("the field must have finite positive extents, got {width_m} × {height_m} m");
    }
    Site::rectangle("field", width_m, height_m)
        .map_err(|problem| anyhow::anyhow!("the field: {problem}"))
}
