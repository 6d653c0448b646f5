//! WebDataset shards: tar files in which a sample is the run of consecutive members that share a
//! key. A member `dir/KEY.FIELD` belongs to sample `dir/KEY` with field `FIELD`: the key is the
//! path up to the first dot of the file name, the field is everything after it (so
//! `s_000001.mfcd#camera-rgb+images_0.jpeg` has the field `mfcd#camera-rgb+images_0.jpeg`).
//! This is WebDataset's own grouping rule.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

/// One sample: its key and the bytes of each field.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WdsSample {
    pub key: String,
    pub fields: BTreeMap<String, Vec<u8>>,
}

/// What a shard gave: its samples in file order, and the error that stopped the reading early
/// (a truncated or corrupt tar), if any. The samples before the error are complete; the one being
/// read when it happened is dropped.
#[derive(Debug, Default)]
pub struct ShardRead {
    pub samples: Vec<WdsSample>,
    pub error: Option<String>,
}

/// Splits a member path into (key, field); None for names without a dot (not a sample member).
pub fn split_member(path: &str) -> Option<(&str, &str)> {
    let name_start = path.rfind('/').map_or(0, |i| i + 1);
    let dot = path[name_start..].find('.')? + name_start;
    if dot == name_start {
        return None;
    }
    Some((&path[..dot], &path[dot + 1..]))
}

/// Reads every sample of one shard. The file must open; everything after that is reported in
/// [`ShardRead::error`] so that the complete samples are kept.
pub fn read_shard(path: &Path) -> std::io::Result<ShardRead> {
    let file = File::open(path)?;
    Ok(read_shard_from(file))
}

/// [`read_shard`] over any reader.
pub fn read_shard_from<R: Read>(reader: R) -> ShardRead {
    let mut archive = tar::Archive::new(reader);
    let mut out = ShardRead::default();
    let mut current: Option<WdsSample> = None;
    let entries = match archive.entries() {
        Ok(e) => e,
        Err(e) => {
            out.error = Some(format!("not a tar archive: {e}"));
            return out;
        }
    };
    for entry in entries {
        let mut entry = match entry {
            Ok(e) => e,
            Err(e) => {
                out.error = Some(format!("corrupt tar member header: {e}"));
                current = None;
                break;
            }
        };
        if !entry.header().entry_type().is_file() {
            continue;
        }
        let name = match entry.path() {
            Ok(p) => p.to_string_lossy().to_string(),
            Err(e) => {
                out.error = Some(format!("member with an unreadable name: {e}"));
                current = None;
                break;
            }
        };
        let Some((key, field)) = split_member(&name) else {
            continue;
        };
        // A member of another key closes the sample before it.
        if current.as_ref().is_some_and(|s| s.key != key) {
            out.samples.extend(current.take());
        }
        let size = entry.size();
        let mut bytes = Vec::with_capacity(size as usize);
        let read = entry.read_to_end(&mut bytes);
        if read.is_err() || bytes.len() as u64 != size {
            let why = read.err().map_or_else(String::new, |e| format!(": {e}"));
            out.error = Some(format!(
                "member `{name}` is truncated ({} of {size} bytes){why}",
                bytes.len()
            ));
            current = None;
            break;
        }
        let sample = current.get_or_insert_with(|| WdsSample {
            key: key.to_string(),
            fields: BTreeMap::new(),
        });
        sample.fields.insert(field.to_string(), bytes);
    }
    out.samples.extend(current);
    out
}

/// The shard files of a folder (`*.tar`), in name order; shards are numbered, so name order is
/// their order.
pub fn list_shards(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut shards: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "tar"))
        .collect();
    shards.sort();
    Ok(shards)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tar_of(members: &[(&str, &[u8])]) -> Vec<u8> {
        let mut b = tar::Builder::new(Vec::new());
        for (name, data) in members {
            let mut h = tar::Header::new_gnu();
            h.set_size(data.len() as u64);
            h.set_mode(0o644);
            h.set_cksum();
            b.append_data(&mut h, name, *data).unwrap();
        }
        b.into_inner().unwrap()
    }

    #[test]
    fn members_split_at_the_first_dot_of_the_name() {
        assert_eq!(
            split_member("seq/s_01.mfcd#camera-rgb+images_0.jpeg"),
            Some(("seq/s_01", "mfcd#camera-rgb+images_0.jpeg"))
        );
        assert_eq!(split_member("a.b/c.d.e"), Some(("a.b/c", "d.e")));
        assert_eq!(split_member("noext"), None);
        assert_eq!(split_member("dir/.hidden"), None);
    }

    #[test]
    fn consecutive_members_form_samples() {
        let t = tar_of(&[("a.x.pth", b"1"), ("a.y.json", b"2"), ("b.x.pth", b"3")]);
        let r = read_shard_from(&t[..]);
        assert!(r.error.is_none());
        assert_eq!(r.samples.len(), 2);
        assert_eq!(r.samples[0].key, "a");
        assert_eq!(r.samples[0].fields["y.json"], b"2");
        assert_eq!(r.samples[1].fields["x.pth"], b"3");
    }

    #[test]
    fn truncation_keeps_the_complete_samples() {
        let big = vec![7u8; 3000];
        let t = tar_of(&[("a.x", b"1"), ("b.x", b"2"), ("c.x", &big)]);
        // Cut inside the last member's data.
        let cut = &t[..t.len() - 1024 - 2000];
        let r = read_shard_from(cut);
        assert!(r.error.as_deref().unwrap().contains("c.x"), "{:?}", r.error);
        let keys: Vec<&str> = r.samples.iter().map(|s| s.key.as_str()).collect();
        assert_eq!(keys, ["a", "b"]);
    }
}
