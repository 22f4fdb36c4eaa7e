//! `/proc` readings of a process, shared by the benches (of the real `fleet` binary they
//! spawn, or their own): CPU time from `/proc/<pid>/stat` and memory from
//! `/proc/<pid>/status`.

use std::process::Command;

use anyhow::Context;

/// Clock ticks per second of `/proc/<pid>/stat` times (`getconf CLK_TCK`, else 100).
pub fn clock_ticks_per_s() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|output| String::from_utf8(output.stdout).ok())
        .and_then(|text| text.trim().parse::<f64>().ok())
        .filter(|ticks| *ticks > 0.0)
        .unwrap_or(100.0)
}

/// User + system CPU time of process `pid` (all its threads), in clock ticks.
pub fn cpu_ticks(pid: u32) -> anyhow::Result<u64> {
    let path = format!("/proc/{pid}/stat");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    stat_ticks(&text)
}

/// utime + stime of a `stat` line (of a process or of one of its threads).
fn stat_ticks(text: &str) -> anyhow::Result<u64> {
    // Fields after the parenthesised command name (which may hold spaces): state is the
    // first (field 3 of proc(5)), utime field 14, stime field 15.
    let after_name = text.rsplit_once(')').map(|(_, rest)| rest).context("no ')' in stat")?;
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let field = |index: usize| -> anyhow::Result<u64> {
        fields.get(index).context("short stat line")?.parse().context("stat field")
    };
    Ok(field(11)? + field(12)?)
}

/// User + system CPU time of each thread of process `pid`, in clock ticks, summed by thread
/// name with trailing digits and separators dropped (`rx-0` and `rx-1` count as `rx`), largest
/// first. Threads that ended meanwhile are not in it, so compare two readings per name.
pub fn thread_cpu_ticks(pid: u32) -> anyhow::Result<Vec<(String, u64)>> {
    let dir = format!("/proc/{pid}/task");
    let mut by_name: Vec<(String, u64)> = Vec::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {dir}"))? {
        let path = entry?.path();
        // A thread may end between the listing and the reads: skip it.
        let (Ok(comm), Ok(stat)) = (
            std::fs::read_to_string(path.join("comm")),
            std::fs::read_to_string(path.join("stat")),
        ) else {
            continue;
        };
        let name =
            comm.trim().trim_end_matches(|c: char| c.is_ascii_digit() || c == '-' || c == '_');
        let ticks = stat_ticks(&stat)?;
        match by_name.iter_mut().find(|(known, _)| known == name) {
            Some((_, total)) => *total += ticks,
            None => by_name.push((name.to_owned(), ticks)),
        }
    }
    by_name.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    Ok(by_name)
}

/// Resident set size now and its peak (`VmRSS`, `VmHWM` of `/proc/<pid>/status`), KiB.
pub fn memory_kib(pid: u32) -> anyhow::Result<(u64, u64)> {
    let [rss_kib, peak_kib] = status_kib(pid, ["VmRSS:", "VmHWM:"])?;
    Ok((rss_kib, peak_kib))
}

/// Resident memory of process `pid`, split into anonymous and file-backed pages, KiB.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResidentKib {
    /// All resident pages (`VmRSS`).
    pub rss_kib: u64,
    /// Anonymous pages (`RssAnon`): heap, stacks, the allocator's arenas; where a leak shows.
    pub anon_kib: u64,
    /// File-backed pages (`RssFile`): the binary's code and data as its paths first run.
    pub file_kib: u64,
}

/// [`ResidentKib`] of process `pid` now.
pub fn resident_kib(pid: u32) -> anyhow::Result<ResidentKib> {
    let [rss_kib, anon_kib, file_kib] = status_kib(pid, ["VmRSS:", "RssAnon:", "RssFile:"])?;
    Ok(ResidentKib { rss_kib, anon_kib, file_kib })
}

/// The kB fields `names` of `/proc/<pid>/status`, in that order.
fn status_kib<const N: usize>(pid: u32, names: [&str; N]) -> anyhow::Result<[u64; N]> {
    let path = format!("/proc/{pid}/status");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    let mut values = [0; N];
    for (value, name) in values.iter_mut().zip(names) {
        let line = text
            .lines()
            .find(|line| line.starts_with(name))
            .with_context(|| format!("no {name}"))?;
        *value = line.split_whitespace().nth(1).context("no value")?.parse().context("number")?;
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_this_process() -> anyhow::Result<()> {
        let pid = std::process::id();
        let (rss, peak) = memory_kib(pid)?;
        assert!(rss > 0 && peak >= rss);
        let split = resident_kib(pid)?;
        assert!(split.anon_kib > 0 && split.anon_kib + split.file_kib <= split.rss_kib);
        // Burn a little CPU so that at least the read itself works; the value may be 0.
        let _ = cpu_ticks(pid)?;
        let threads = thread_cpu_ticks(pid)?;
        assert!(!threads.is_empty(), "this process has a thread");
        assert!(clock_ticks_per_s() > 0.0);
        Ok(())
    }
}
