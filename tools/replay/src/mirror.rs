//! Rebuilding the daemon's configuration from a recording alone: every attached file is
//! written into a private folder at its original absolute path (below the folder), so the
//! configuration's relative paths — and a suspension file's own relative `stack_path` /
//! `attitude_path` — find the recorded copies; absolute paths in the configuration and the
//! plugins' `params` are redirected into the folder when the recording has that file.

use crate::recording::Recording;
use anyhow::Context;
use chiron_daemon::config::DaemonConfig;
use std::path::{Component, Path, PathBuf};

/// A private folder holding the recording's files; removed when dropped.
pub struct Mirror {
    /// The folder.
    pub root: PathBuf,
}

impl Drop for Mirror {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

/// `p` with `.` and `..` resolved lexically (no file-system access).
pub fn normalize(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

impl Mirror {
    /// The mirrored location of original path `p` (absolute, normalised).
    pub fn path_of(&self, p: &Path) -> PathBuf {
        let p = normalize(p);
        self.root.join(p.strip_prefix("/").unwrap_or(&p))
    }

    /// Writes the recording's files (those with a path as name; `cwd` completes relative
    /// names) into a new private folder.
    pub fn create(rec: &Recording) -> anyhow::Result<Mirror> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let root =
            std::env::temp_dir().join(format!("chiron-replay-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&root)
            .with_context(|| format!("cannot create {}", root.display()))?;
        let m = Mirror { root };
        let cwd = PathBuf::from(rec.metadata.get("cwd").cloned().unwrap_or_default());
        for a in &rec.attachments {
            if a.name.starts_with('<') {
                continue; // the daemon's built-in files: the replay has them built in too
            }
            let dest = m.path_of(&cwd.join(&a.name));
            if let Some(dir) = dest.parent() {
                std::fs::create_dir_all(dir)?;
            }
            std::fs::write(&dest, &a.data)
                .with_context(|| format!("cannot write {}", dest.display()))?;
        }
        Ok(m)
    }

    /// The daemon's configuration as recorded (metadata `daemon_config` names its attachment),
    /// its file references redirected into the mirror, with `override_file` (a suspension
    /// file) given to every impedance_control / omnisteering plugin instead of its own.
    pub fn daemon_config(
        &self,
        rec: &Recording,
        override_file: Option<&Path>,
    ) -> anyhow::Result<DaemonConfig> {
        let name = rec
            .metadata
            .get("daemon_config")
            .filter(|n| !n.is_empty())
            .context(
                "the recording names no daemon configuration (record with `chiron-monitor --config FILE`, the file chirond runs)",
            )?;
        anyhow::ensure!(
            rec.attachments.iter().any(|a| &a.name == name),
            "the recording lacks the attachment {name} its metadata names"
        );
        let cwd = PathBuf::from(rec.metadata.get("cwd").cloned().unwrap_or_default());
        let path = self.path_of(&cwd.join(name));
        let mut cfg = DaemonConfig::load(&path)
            .with_context(|| format!("the recorded configuration {name}"))?;
        let redirect = |p: &mut PathBuf| {
            if p.is_absolute() && !p.starts_with(&self.root) {
                let m = self.path_of(p);
                if m.is_file() {
                    *p = m;
                }
            }
        };
        for p in [&mut cfg.robot.urdf_path, &mut cfg.robot.robot_config_path]
            .into_iter()
            .flatten()
        {
            redirect(p);
        }
        for pc in cfg.plugins.values_mut() {
            if let Some(map) = pc.params.as_mapping_mut() {
                for key in ["config", "stack_path", "stab_controller_path"] {
                    if let Some(serde_yaml::Value::String(s)) = map.get_mut(key) {
                        let mut p = PathBuf::from(&*s);
                        redirect(&mut p);
                        *s = p.display().to_string();
                    }
                }
            }
        }
        if let Some(file) = override_file {
            apply_override(&mut cfg, file)?;
        }
        Ok(cfg)
    }
}

/// Gives suspension file `file` to every impedance_control / omnisteering plugin of `cfg`
/// (replacing its `config`, `stack_path`, `stab_controller_path` and `stiffness`; the other
/// params stay). Errors: no such plugin, or `file` is not a suspension file.
pub fn apply_override(cfg: &mut DaemonConfig, file: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read the override {}", file.display()))?;
    let v: serde_yaml::Value = serde_yaml::from_str(&text)
        .with_context(|| format!("the override {} is not YAML", file.display()))?;
    anyhow::ensure!(
        v.get("stack_path").is_some(),
        "the override {} is not a suspension file (config/controllers/suspension.yaml's shape: it has no stack_path)",
        file.display()
    );
    let abs = std::fs::canonicalize(file)?;
    let mut n = 0;
    for pc in cfg.plugins.values_mut() {
        if !matches!(pc.kind.as_str(), "impedance_control" | "omnisteering") {
            continue;
        }
        if !pc.params.is_mapping() {
            pc.params = serde_yaml::Value::Mapping(Default::default());
        }
        let map = pc.params.as_mapping_mut().expect("a mapping");
        for key in ["stiffness", "stack_path", "stab_controller_path"] {
            map.remove(key);
        }
        map.insert(
            "config".into(),
            serde_yaml::Value::String(abs.display().to_string()),
        );
        n += 1;
    }
    anyhow::ensure!(
        n > 0,
        "the recorded configuration has no impedance_control or omnisteering plugin to override"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_resolves_dots_lexically() {
        assert_eq!(
            normalize(Path::new("/a/b/../c/./d.yaml")),
            PathBuf::from("/a/c/d.yaml")
        );
    }
}
