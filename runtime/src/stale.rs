//! What dead rig processes leave behind, and cleaning it. iceoryx2 removes a dead node's
//! resources when it can read the node's details (its name and config); a process killed in the
//! first milliseconds, while iceoryx2 was still creating its node, can leave a node without them
//! (or its details without a node), which iceoryx2 neither cleans (it falls back to its global
//! config, whose prefix is not the rig's) nor lists. Such a node has registered nothing yet (no
//! service, no port), so its files are all there is: the rig removes them itself.

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::bus::{PREFIX, config};

/// Node details with no node whose age is beyond this are leftovers (iceoryx2 creates the node's
/// monitor microseconds after its details).
const ORPHAN_AGE: Duration = Duration::from_secs(30);

/// What a cleanup did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes whose resources are gone now.
    pub cleaned: usize,
    /// What could not be cleaned, each with the files to remove by hand.
    pub left: Vec<String>,
}

/// A dead node, as `rig doctor` reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    /// `<role>-<run id>`, or `<unnamed>` when its details are missing.
    pub name: String,
    /// Whether the next cleanup removes it (by iceoryx2, or the rig's own for a node killed while
    /// starting); when not, `files` are what to remove.
    pub cleanable: bool,
    pub files: Vec<PathBuf>,
}

fn node_dir() -> PathBuf {
    PathBuf::from(config().global.node_dir().to_string())
}

fn prefix() -> String {
    String::from_utf8_lossy(PREFIX).into_owned()
}

/// The files of node `id` under `dir`: its monitor (three files) and its folder.
fn node_files(dir: &Path, id: u128) -> Vec<PathBuf> {
    let monitor = format!("{}{id}.node_monitor", prefix());
    let mut files: Vec<PathBuf> =
        ["", "_context", "_owner_lock"].iter().map(|s| dir.join(format!("{monitor}{s}"))).collect();
    files.push(dir.join(id.to_string()));
    files
}

/// Whether node `id`'s folder holds nothing but (at most) its details: it registered no service
/// and no port, so removing its files removes all of it.
fn registered_nothing(dir: &Path, id: u128) -> bool {
    let details = format!("{}node.details", prefix());
    match std::fs::read_dir(dir.join(id.to_string())) {
        Ok(entries) => entries.flatten().all(|e| e.file_name().to_string_lossy() == details),
        Err(e) => e.kind() == std::io::ErrorKind::NotFound,
    }
}

fn remove_node_files(dir: &Path, id: u128) -> bool {
    let mut ok = true;
    for f in node_files(dir, id) {
        let r = if f.is_dir() { std::fs::remove_dir_all(&f) } else { std::fs::remove_file(&f) };
        ok &= r.is_ok() || r.is_err_and(|e| e.kind() == std::io::ErrorKind::NotFound);
    }
    ok
}

fn monitor_exists(dir: &Path, id: u128) -> bool {
    node_files(dir, id)[0].exists()
}

fn dead_nodes() -> Vec<iceoryx2::node::DeadNodeView<ipc::Service>> {
    let mut views = vec![];
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Dead(v) = state {
            views.push(v);
        }
        CallbackProgression::Continue
    });
    views
}

/// Removes the stale resources of every dead rig node (a killed run's), and details left without
/// a node; says what it could not remove.
pub fn cleanup_dead_nodes() -> Cleanup {
    cleanup(ORPHAN_AGE)
}

/// [`cleanup_dead_nodes`], taking node details without a node as leftovers from `orphan_age` on.
pub fn cleanup(orphan_age: Duration) -> Cleanup {
    let dir = node_dir();
    let mut out = Cleanup::default();
    for v in dead_nodes() {
        let id = v.id().value();
        let by_iceoryx2 = v.details().is_some() && v.try_remove_stale_resources().is_ok();
        // What iceoryx2 could not remove, the rig removes when the node registered nothing.
        let gone =
            (by_iceoryx2 && !monitor_exists(&dir, id)) || (registered_nothing(&dir, id) && remove_node_files(&dir, id));
        if gone {
            out.cleaned += 1;
        } else {
            let files: Vec<String> = node_files(&dir, id).iter().map(|f| f.display().to_string()).collect();
            out.left.push(format!("node {id}: remove {} (with no rig process running)", files.join(" ")));
        }
    }
    out.cleaned += remove_orphan_details(&dir, orphan_age);
    out
}

/// Node folders of the rig's prefix with details and no monitor, older than `age`: a process
/// killed between the two. Returns how many were removed.
fn remove_orphan_details(dir: &Path, age: Duration) -> usize {
    let details = format!("{}node.details", prefix());
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut n = 0;
    for e in entries.flatten() {
        let Some(id) = e.file_name().to_str().and_then(|s| s.parse::<u128>().ok()) else { continue };
        let path = e.path();
        let old =
            std::fs::metadata(&path).and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|el| el >= age));
        let ours = path.join(&details).is_file();
        if ours
            && old
            && !monitor_exists(dir, id)
            && registered_nothing(dir, id)
            && std::fs::remove_dir_all(&path).is_ok()
        {
            n += 1;
        }
    }
    n
}

/// Node folders of the rig's prefix with details and no monitor, older than `age` (what
/// [`cleanup`] would remove).
pub fn orphan_details(age: Duration) -> Vec<PathBuf> {
    let dir = node_dir();
    let details = format!("{}node.details", prefix());
    let Ok(entries) = std::fs::read_dir(&dir) else { return vec![] };
    entries
        .flatten()
        .filter_map(|e| {
            let id = e.file_name().to_str().and_then(|s| s.parse::<u128>().ok())?;
            let old = e.metadata().and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|el| el >= age));
            (old && e.path().join(&details).is_file() && !monitor_exists(&dir, id)).then(|| e.path())
        })
        .collect()
}

/// Every dead rig node and whether the next cleanup removes it (nothing is changed).
pub fn survey() -> Vec<DeadNode> {
    let dir = node_dir();
    dead_nodes()
        .into_iter()
        .map(|v| {
            let id = v.id().value();
            let name = v.details().as_ref().map_or_else(|| "<unnamed>".to_string(), |d| d.name().to_string());
            DeadNode {
                name,
                cleanable: v.details().is_some() || registered_nothing(&dir, id),
                files: node_files(&dir, id),
            }
        })
        .collect()
}
