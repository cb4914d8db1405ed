//! The plugins `chirond` can run, and the one table that builds them by their configured
//! `type:` name ([`REGISTRY`]); the "known plugins" of an unknown-type error are read from it.

pub mod homing;
pub mod impedance;
pub mod omnisteering;

use crate::plugin::Plugin;
use crate::robot::RobotDescription;
use std::path::Path;

/// What a plugin constructor is given.
pub struct BuildContext<'a> {
    /// The robot the daemon controls.
    pub robot: &'a RobotDescription,
    /// The plugin's `params` (null or absent: the plugin's defaults).
    pub params: &'a serde_yaml::Value,
    /// The folder relative paths in the configuration are taken from.
    pub config_dir: &'a Path,
}

/// Builds one plugin from its `params`; the error says what is wrong with them (the caller
/// names the file, line and field). Allocation happens here, before the RT loop starts.
pub type Constructor = fn(&BuildContext<'_>) -> Result<Box<dyn Plugin>, String>;

/// Every plugin type, by the name a configuration's `type:` gives it (equal to the plugin's
/// [`Plugin::kind`]).
pub const REGISTRY: &[(&str, Constructor)] = &[
    ("homing", build_homing),
    ("impedance_control", build_impedance_control),
    ("omnisteering", build_omnisteering),
];

/// The constructor of plugin type `kind`, if there is one.
pub fn constructor(kind: &str) -> Option<Constructor> {
    REGISTRY.iter().find(|(k, _)| *k == kind).map(|(_, c)| *c)
}

/// The known plugin types, comma-separated, in [`REGISTRY`] order.
pub fn known_kinds() -> String {
    REGISTRY
        .iter()
        .map(|(k, _)| *k)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A plugin's `params` (null or absent: the defaults); the error is serde's message.
pub fn parse_params<T: Default + serde::de::DeserializeOwned>(
    params: &serde_yaml::Value,
) -> Result<T, String> {
    if params.is_null() {
        Ok(T::default())
    } else {
        serde_yaml::from_value(params.clone()).map_err(|e| e.to_string())
    }
}

fn build_homing(cx: &BuildContext<'_>) -> Result<Box<dyn Plugin>, String> {
    let params: homing::HomingParams = parse_params(cx.params)?;
    params.validate()?;
    Ok(Box::new(homing::Homing::new(cx.robot, params)))
}

fn build_impedance_control(cx: &BuildContext<'_>) -> Result<Box<dyn Plugin>, String> {
    let params: impedance::ImpedanceParams = parse_params(cx.params)?;
    let sc = params.load(cx.config_dir)?;
    Ok(Box::new(
        impedance::ImpedanceControl::from_params(&cx.robot.model, &sc, &params)?
            .with_bounds(cx.robot.operator_bounds),
    ))
}

/// The rigid baseline: reads the same parameters as `impedance_control` (the suspension
/// file's `omnisteering` block and `heading_hold_gain`).
fn build_omnisteering(cx: &BuildContext<'_>) -> Result<Box<dyn Plugin>, String> {
    let params: impedance::ImpedanceParams = parse_params(cx.params)?;
    let sc = params.load(cx.config_dir)?;
    Ok(Box::new(
        omnisteering::OmniSteering::new(cx.robot, &sc)?.with_bounds(cx.robot.operator_bounds),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DaemonConfig;

    #[test]
    fn every_registered_name_builds_the_plugin_of_that_kind() {
        let cfg = DaemonConfig::default();
        let robot = RobotDescription::load(&cfg).unwrap();
        for (kind, build) in REGISTRY {
            let cx = BuildContext {
                robot: &robot,
                params: &serde_yaml::Value::Null,
                config_dir: Path::new("."),
            };
            let plugin = build(&cx).unwrap_or_else(|e| panic!("{kind}: {e}"));
            assert_eq!(plugin.kind(), *kind);
            assert!(constructor(kind).is_some());
        }
        assert!(constructor("warp_drive").is_none());
        assert_eq!(known_kinds(), "homing, impedance_control, omnisteering");
    }
}
