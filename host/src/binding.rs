//! A model bound to its plant: an agent's JSON sidecar records the plant fingerprint of the
//! data set it was trained on (`"plant"`: [`crate::agent::plant_fingerprint`] of the surrogate
//! fitted from it, 16 hex digits), and `sapo export`, `eval` and `sim` refuse to use an agent
//! on a plant with another fingerprint unless told `--allow-other-plant`. The exporter then
//! writes the fingerprint of the surrogate it exports for into the weight blob, and the
//! controller refuses weights bound to another surrogate at boot.
//!
//! A sidecar without the field (written before fingerprints existed, or by a hand-off tool)
//! is accepted with a warning on stderr: nothing says which plant it belongs to. `sapo train`
//! always writes the field, and the agents committed in `models/` carry it.

use crate::problem::Surrogate;
use std::path::Path;

/// The sidecar key.
pub const KEY: &str = "plant";

/// The plant fingerprint as the sidecar and the messages write it.
pub fn hex(fp: u64) -> String {
    format!("{fp:016x}")
}

/// The plant fingerprint an agent's metadata records (its sidecar, or the copy in the
/// checkpoint's header when there is no sidecar), if it records one.
pub fn agent_plant(agent: &Path) -> crate::Result<Option<u64>> {
    let side = crate::agent::checkpoint::sidecar_path(agent);
    let v = crate::agent::checkpoint::read_metadata(agent)?;
    match v.get(KEY) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::String(s)) => u64::from_str_radix(s, 16).map(Some).map_err(|_| {
            crate::Error::Input(format!(
                "{}: `{KEY}` must be 16 hex digits, got `{s}`",
                side.display()
            ))
        }),
        Some(other) => Err(crate::Error::Input(format!(
            "{}: `{KEY}` must be a hex string, got {other}",
            side.display()
        ))),
    }
}

/// Writes the plant fingerprint into an agent's sidecar as its last field (every other field
/// keeps its text and order).
pub fn record_agent_plant(agent: &Path, fp: u64) -> crate::Result<()> {
    let side = crate::agent::checkpoint::sidecar_path(agent);
    let failed = |e: std::io::Error| crate::Error::write(&side, e);
    let text = std::fs::read_to_string(&side).map_err(failed)?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let obj = v.as_object().ok_or_else(|| {
        failed(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "not a JSON object",
        ))
    })?;
    let out = if obj.contains_key(KEY) || obj.is_empty() {
        let mut v = v.clone();
        if let Some(o) = v.as_object_mut() {
            o.insert(KEY.into(), serde_json::Value::String(hex(fp)));
        }
        serde_json::to_string_pretty(&v)? + "\n"
    } else {
        // The object's closing brace is the text's last non-blank character.
        let body = text.trim_end();
        let body = body.strip_suffix('}').unwrap_or(body).trim_end();
        format!("{body},\n  \"{KEY}\": \"{}\"\n}}\n", hex(fp))
    };
    std::fs::write(&side, out).map_err(failed)?;
    // The header's copy says the same (a checkpoint alone stays bound to its plant).
    if agent.is_file() {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&side).map_err(failed)?)?;
        crate::agent::checkpoint::rewrite_header(agent, &v)?;
    }
    Ok(())
}

/// Refuses an agent whose metadata (the sidecar, or the checkpoint's header) is for another
/// plant size than the data's (`n` gap components, `m` actuators): no flag makes such an
/// agent usable. Bad input naming the metadata's file and both sizes.
pub fn check_agent_size(agent: &Path, surrogate: &Surrogate) -> crate::Result<()> {
    let v = crate::agent::checkpoint::read_metadata(agent)?;
    let sizes = v.get("arch").unwrap_or(&v);
    let size = |k: &str| sizes.get(k).and_then(|x| x.as_u64());
    let (Some(n), Some(m)) = (size("n"), size("m")) else {
        // The checkpoint reader refuses metadata without the sizes, naming what is missing.
        return Ok(());
    };
    if (n, m) != (surrogate.n as u64, surrogate.m as u64) {
        let side = crate::agent::checkpoint::sidecar_path(agent);
        let from = if side.is_file() {
            side
        } else {
            agent.to_path_buf()
        };
        return Err(crate::Error::Input(format!(
            "{}: the agent is for n = {n}, m = {m}; the data has n = {}, m = {}",
            from.display(),
            surrogate.n,
            surrogate.m
        )));
    }
    Ok(())
}

/// Checks that `agent` was trained on the plant of `surrogate` (see the module docs);
/// `allow` (`--allow-other-plant`) turns a mismatch into a warning.
pub fn check_agent_plant(agent: &Path, surrogate: &Surrogate, allow: bool) -> crate::Result<()> {
    check_agent_size(agent, surrogate)?;
    let here = crate::agent::plant_fingerprint(surrogate)?;
    match agent_plant(agent)? {
        Some(fp) if fp == here => Ok(()),
        Some(fp) => {
            let msg = format!(
                "{} was trained on plant {} but the data given is plant {}",
                agent.display(),
                hex(fp),
                hex(here)
            );
            if allow {
                eprintln!("warning: {msg} (--allow-other-plant)");
                Ok(())
            } else {
                Err(crate::Error::Input(format!(
                    "{msg}; give the agent's data set with --data, or --allow-other-plant to use it anyway"
                )))
            }
        }
        None => {
            eprintln!(
                "warning: {} records no plant fingerprint; not checked against plant {}",
                agent.display(),
                hex(here)
            );
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_fingerprint_is_appended_and_read_back() {
        let dir = std::env::temp_dir().join(format!("sapo-binding-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let agent = dir.join("a.safetensors");
        let side = crate::rl::checkpoint::sidecar_path(&agent);
        std::fs::write(&side, "{\n  \"format\": \"x\",\n  \"b\": [1, 2]\n}\n").unwrap();
        assert_eq!(agent_plant(&agent).unwrap(), None);
        record_agent_plant(&agent, 0xfadf_df13_09ec_d325).unwrap();
        assert_eq!(
            std::fs::read_to_string(&side).unwrap(),
            "{\n  \"format\": \"x\",\n  \"b\": [1, 2],\n  \"plant\": \"fadfdf1309ecd325\"\n}\n"
        );
        assert_eq!(agent_plant(&agent).unwrap(), Some(0xfadf_df13_09ec_d325));
        // Again: replaced, not duplicated.
        record_agent_plant(&agent, 1).unwrap();
        assert_eq!(agent_plant(&agent).unwrap(), Some(1));
        std::fs::write(&side, "{\"plant\": \"xyz\"}").unwrap();
        let e = agent_plant(&agent).unwrap_err();
        assert!(e.to_string().contains("16 hex digits"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
