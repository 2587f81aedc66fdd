//! Safetensors files that carry their own checksum: the 64-bit FNV-1a of the tensor data
//! is stored in the header's `__metadata__` (key `uwdt_fnv1a64`), which every safetensors
//! reader ignores, and checked on every load — a flipped byte in a model or a checkpoint is
//! an error naming the file, never a silently different policy. Files written before the
//! seal (no key) still load.

use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// The metadata key of the checksum.
pub const KEY: &str = "uwdt_fnv1a64";

/// Header length, header JSON and data of a safetensors byte string.
fn split(bytes: &[u8]) -> Result<(serde_json::Map<String, serde_json::Value>, &[u8]), String> {
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
        .ok_or("shorter than a safetensors header")?;
    let end = usize::try_from(n)
        .ok()
        .and_then(|n| n.checked_add(8))
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| format!("header length {n} runs past the end of the file"))?;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..end]).map_err(|e| format!("header is not JSON: {e}"))?;
    Ok((header, &bytes[end..]))
}

/// `bytes` (a safetensors file) with the checksum of its data written into the header.
pub fn seal(bytes: &[u8]) -> Result<Vec<u8>, String> {
    let (mut header, data) = split(bytes)?;
    let sum = format!("{:016x}", uwdt_store::fnv1a64(data));
    let meta = header
        .entry("__metadata__")
        .or_insert_with(|| serde_json::Value::Object(Default::default()));
    meta.as_object_mut()
        .ok_or("__metadata__ is not an object")?
        .insert(KEY.into(), serde_json::Value::String(sum));
    let mut text = serde_json::to_vec(&header).expect("JSON");
    // the data section stays 8-byte aligned, as safetensors writers keep it
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + data.len());
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(data);
    Ok(out)
}

/// Checks a sealed file's checksum (files without one pass).
pub fn verify(bytes: &[u8]) -> Result<(), String> {
    let (header, data) = split(bytes)?;
    let Some(want) = header
        .get("__metadata__")
        .and_then(|m| m.get(KEY))
        .and_then(|v| v.as_str())
    else {
        return Ok(());
    };
    let got = format!("{:016x}", uwdt_store::fnv1a64(data));
    if got != want {
        return Err(format!(
            "checksum mismatch (header {want}, data {got}): the file is damaged"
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
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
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
        // an unsealed file (written before the seal) still loads
        candle_core::safetensors::save(&map, &p).unwrap();
        assert!(load(&p).is_ok());
        // a header that claims to be longer than the file
        std::fs::write(&p, 1_000_000u64.to_le_bytes()).unwrap();
        assert!(load(&p).unwrap_err().contains("runs past"));
    }
}
