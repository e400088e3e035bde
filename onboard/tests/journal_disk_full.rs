//! The outbox journal on a full disk (issue 20): a failed append leaves no torn line, what
//! was journaled before stays readable, and once there is space again the pending records
//! are rewritten whole. Needs root for a size-limited tmpfs; skipped with the reason
//! otherwise.

use cairn_onboard::gcs_link::{JournalOp, OutboxRecord};
use cairn_onboard::shell::Journal;
use cairn_proto::MessageId;
use std::io::Write;
use std::path::Path;
use std::process::Command;

fn record(i: u128) -> OutboxRecord {
    OutboxRecord {
        id: MessageId::from_u128(i),
        topic: format!("cairn/v1/m/uav-1/clues/{i}"),
        // A clue report's size, so a few fill the small disk.
        payload: format!("{{\"clue\":{i},\"text\":\"{}\"}}", "x".repeat(900)),
    }
}

/// A tmpfs of `kib` KiB at `dir`, unmounted on drop; `None` (with the reason) when this
/// process may not mount.
struct Tmpfs(std::path::PathBuf);
impl Tmpfs {
    fn mount(dir: &Path, kib: u32) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "mount -t tmpfs failed (needs root): {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(Self(dir.to_owned()))
    }
}
impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// Writes a filler file until the disk is full; returns its path.
fn fill(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("filler");
    let mut f = std::fs::File::create(&p).expect("filler");
    let chunk = vec![0u8; 512];
    while f.write_all(&chunk).and_then(|()| f.sync_data()).is_ok() {}
    p
}

#[test]
fn a_full_disk_refuses_appends_without_tearing_the_journal_and_a_rewrite_recovers() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("outbox");
    let _mount = match Tmpfs::mount(&dir, 64) {
        Ok(m) => m,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let (mut j, pending) = Journal::open(&dir).unwrap();
    assert!(pending.is_empty());
    for i in 1..=5 {
        j.append(&JournalOp::Put { record: record(i) }).unwrap();
    }
    j.append(&JournalOp::Ack {
        ids: vec![MessageId::from_u128(1)],
    })
    .unwrap();
    let filler = fill(&dir);

    // Full: appends fail with the OS's reason and the path; nothing half-written stays.
    let mut failed = 0;
    for i in 6..=30 {
        if let Err(e) = j.append(&JournalOp::Put { record: record(i) }) {
            failed += 1;
            let text = e.to_string();
            assert!(text.contains("outbox.journal"), "{text}");
        }
    }
    assert!(failed > 0, "the disk never filled");
    let text = std::fs::read_to_string(dir.join("outbox.journal")).unwrap();
    let (on_disk, bad) = cairn_onboard::gcs_link::replay_journal(&text);
    assert_eq!(bad, 0, "a torn line was left behind");
    assert!(text.ends_with('\n'));
    assert!(on_disk.len() >= 4, "what was journaled before is kept");
    assert!(!j.has_space());
    // A rewrite while still full fails and leaves the old file whole.
    let all: Vec<_> = (2..=30).map(record).collect();
    assert!(j.rewrite_pending(&all).is_err());
    assert_eq!(
        std::fs::read_to_string(dir.join("outbox.journal")).unwrap(),
        text
    );

    // Space again: the pending records are rewritten whole, and appends work.
    std::fs::remove_file(filler).unwrap();
    assert!(j.has_space());
    j.rewrite_pending(&all).unwrap();
    j.append(&JournalOp::Put { record: record(31) }).unwrap();
    drop(j);
    let (_, pending) = Journal::open(&dir).unwrap();
    let ids: Vec<u128> = pending.iter().map(|r| r.id.0.as_u128()).collect();
    assert_eq!(ids, (2..=31).collect::<Vec<_>>());
}
