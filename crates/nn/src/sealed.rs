//! Safetensors files that carry their own checksum, stored in the header's `__metadata__`
//! (which every safetensors reader ignores) and checked on every load: a flipped byte in a
//! model or a checkpoint, or two tensor names swapped, is an error naming the file, never a
//! silently different policy.
//!
//! The seal (`uwdt_seal`) is the 64-bit FNV-1a of the header in a canonical form (keys
//! sorted, the seal itself left out) followed by the tensor data, so it covers every
//! tensor's name, dtype, shape and offsets as well as its bytes. Files sealed by earlier
//! versions (`uwdt_fnv1a64`, the data alone) still load, their data checked; a file with
//! neither is refused: every file uwdt writes is sealed, so an unsealed one was written by
//! something else or had its seal removed.

use candle_core::{Device, Tensor};
use serde_json::Value;
use std::collections::HashMap;
use std::path::Path;

/// The metadata key of the seal (header and data).
pub const KEY: &str = "uwdt_seal";
/// The metadata key of the seal of earlier versions (data only).
pub const LEGACY_KEY: &str = "uwdt_fnv1a64";

/// Header length, header JSON and data of a safetensors byte string.
fn split(bytes: &[u8]) -> Result<(serde_json::Map<String, Value>, &[u8]), String> {
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
        .ok_or("shorter than a safetensors header")?;
    let end = usize::try_from(n)
        .ok()
        .and_then(|n| n.checked_add(8))
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| format!("header length {n} runs past the end of the file"))?;
    let header: serde_json::Map<String, Value> =
        serde_json::from_slice(&bytes[8..end]).map_err(|e| format!("header is not JSON: {e}"))?;
    Ok((header, &bytes[end..]))
}

/// The seal of a header (its seals left out) and data.
fn seal_of(header: &serde_json::Map<String, Value>, data: &[u8]) -> String {
    let mut h = header.clone();
    if let Some(Value::Object(meta)) = h.get_mut("__metadata__") {
        meta.remove(KEY);
        meta.remove(LEGACY_KEY);
    }
    let mut bytes = uwdt_store::canonical_json(&Value::Object(h)).into_bytes();
    bytes.extend_from_slice(data);
    format!("{:016x}", uwdt_store::fnv1a64(&bytes))
}

/// `bytes` (a safetensors file) with its seal written into the header.
pub fn seal(bytes: &[u8]) -> Result<Vec<u8>, String> {
    let (mut header, data) = split(bytes)?;
    let meta = header
        .entry("__metadata__")
        .or_insert_with(|| Value::Object(Default::default()));
    let meta = meta
        .as_object_mut()
        .ok_or("__metadata__ is not an object")?;
    meta.remove(LEGACY_KEY);
    meta.remove(KEY);
    let sum = seal_of(&header, data);
    header
        .get_mut("__metadata__")
        .and_then(Value::as_object_mut)
        .expect("inserted above")
        .insert(KEY.into(), Value::String(sum));
    let mut text = serde_json::to_vec(&header).expect("JSON");
    // the data section stays 8-byte aligned, as safetensors writers keep it
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + data.len());
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(data);
    Ok(out)
}

/// Checks a file's seal: the header and data under `uwdt_seal`, the data under an earlier
/// version's `uwdt_fnv1a64`; a file with neither is refused.
pub fn verify(bytes: &[u8]) -> Result<(), String> {
    let (header, data) = split(bytes)?;
    let meta = header.get("__metadata__").and_then(Value::as_object);
    let get = |key: &str| meta.and_then(|m| m.get(key)).and_then(Value::as_str);
    let (want, got) = if let Some(want) = get(KEY) {
        (want, seal_of(&header, data))
    } else if let Some(want) = get(LEGACY_KEY) {
        (want, format!("{:016x}", uwdt_store::fnv1a64(data)))
    } else {
        return Err(format!(
            "not sealed: its header's __metadata__ has no `{KEY}` (every model and checkpoint uwdt writes carries one; this file was written by something else or its seal was removed)"
        ));
    };
    if got != want {
        return Err(format!(
            "checksum mismatch (sealed {want}, file {got}): the file is damaged or was edited"
        ));
    }
    Ok(())
}

/// Writes `tensors` to `path` atomically, sealed.
pub fn save(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<(), String> {
    let out = uwdt_store::AtomicFile::create(path).map_err(|e| e.full_message())?;
    candle_core::safetensors::save(tensors, out.temp_path()).map_err(|e| e.to_string())?;
    let bytes = std::fs::read(out.temp_path()).map_err(|e| e.to_string())?;
    let sealed = seal(&bytes)?;
    std::fs::write(out.temp_path(), sealed).map_err(|e| e.to_string())?;
    out.commit().map_err(|e| e.full_message())
}

/// Reads the tensors of `path`, verifying its seal.
pub fn load(path: &Path) -> Result<HashMap<String, Tensor>, String> {
    let bytes = uwdt_store::read(path).map_err(|e| e.to_string())?;
    load_bytes(&bytes)
}

/// The tensors of a (sealed) safetensors file's bytes, its seal verified.
pub fn load_bytes(bytes: &[u8]) -> Result<HashMap<String, Tensor>, String> {
    verify(bytes)?;
    candle_core::safetensors::load_buffer(bytes, &Device::Cpu).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sealed_file_loads_and_a_flipped_byte_is_named() {
        let d = std::env::temp_dir().join(format!("uwdt-sealed-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("m.safetensors");
        let t = Tensor::from_vec(vec![1f32, 2.0, 3.0, 4.0], 4, &Device::Cpu).unwrap();
        let map: HashMap<String, Tensor> = [("w".to_string(), t)].into_iter().collect();
        save(&map, &p).unwrap();
        let back = load(&p).unwrap();
        assert_eq!(
            back["w"].to_vec1::<f32>().unwrap(),
            vec![1.0, 2.0, 3.0, 4.0]
        );
        // still a plain safetensors file for any other reader
        assert!(candle_core::safetensors::load(&p, &Device::Cpu).is_ok());
        let mut bytes = std::fs::read(&p).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x01;
        std::fs::write(&p, &bytes).unwrap();
        let e = load(&p).unwrap_err();
        assert!(e.contains("checksum mismatch"), "{e}");
        // an unsealed file is refused; one sealed by an earlier version (data only) loads
        candle_core::safetensors::save(&map, &p).unwrap();
        assert!(load(&p).unwrap_err().contains("not sealed"));
        let plain = std::fs::read(&p).unwrap();
        let (mut header, data) = split(&plain).unwrap();
        header.insert(
            "__metadata__".into(),
            serde_json::json!({ LEGACY_KEY: format!("{:016x}", uwdt_store::fnv1a64(data)) }),
        );
        let mut text = serde_json::to_vec(&header).unwrap();
        while !text.len().is_multiple_of(8) {
            text.push(b' ');
        }
        let mut legacy = (text.len() as u64).to_le_bytes().to_vec();
        legacy.extend_from_slice(&text);
        legacy.extend_from_slice(data);
        assert!(load_bytes(&legacy).is_ok());
        // a header that claims to be longer than the file
        std::fs::write(&p, 1_000_000u64.to_le_bytes()).unwrap();
        assert!(load(&p).unwrap_err().contains("runs past"));
    }

    /// The seal covers the header: two tensors of one shape with their names swapped (the
    /// data untouched), a dtype or shape rewritten, or the seal moved to another key, are
    /// refused.
    #[test]
    fn the_seal_covers_names_shapes_and_its_own_key() {
        let t = |v: f32| Tensor::from_vec(vec![v; 4], 4, &Device::Cpu).unwrap();
        let map: HashMap<String, Tensor> = [("a".to_string(), t(1.0)), ("b".to_string(), t(2.0))]
            .into_iter()
            .collect();
        let d = std::env::temp_dir().join(format!("uwdt-sealed-h-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("m.safetensors");
        save(&map, &p).unwrap();
        let good = std::fs::read(&p).unwrap();
        assert!(load_bytes(&good).is_ok());
        let find = |b: &[u8], what: &str| {
            b.windows(what.len())
                .position(|w| w == what.as_bytes())
                .unwrap_or_else(|| panic!("{what} in the header"))
        };
        let edit = |from: &str, to: &str| -> Vec<u8> {
            assert_eq!(from.len(), to.len());
            let i = find(&good, from);
            let mut b = good.clone();
            b[i..i + from.len()].copy_from_slice(to.as_bytes());
            b
        };
        // the names swapped: "a" and "b" as JSON keys
        let (i, j) = (find(&good, "\"a\":"), find(&good, "\"b\":"));
        let mut swapped = good.clone();
        swapped[i + 1] = b'b';
        swapped[j + 1] = b'a';
        let e = load_bytes(&swapped).unwrap_err();
        assert!(e.contains("mismatch"), "{e}");
        assert!(load_bytes(&edit("F32", "F16")).is_err());
        let renamed = edit(KEY, "uwdt_xxxx");
        assert!(load_bytes(&renamed).unwrap_err().contains("not sealed"));
    }
}
