//! `timing/agent-<id>.network.csv`: what the emulated network did on each link an agent hears,
//! written by the agent when it leaves and read by the coordinator for `summary.json`. One line
//! per link, `receiver,sender` (agent indices from 0) and the counts of
//! [`control::network::LinkCounts`] in its field order.

use std::path::Path;

use control::network::LinkCounts;

const HEADER: &str =
    "receiver,sender,lost_packets,held_ticks,missing_ticks,age_ticks_sum,used_ticks";

/// Why a counts file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum LinkCountsError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: not a line of link counts: `{text}`")]
    Format {
        path: String,
        line: usize,
        text: String,
    },
}

/// One link's counts: (receiver, sender, counts).
pub type LinkCountsRow = (usize, usize, LinkCounts);

pub fn write_link_counts(path: &Path, rows: &[LinkCountsRow]) -> Result<(), LinkCountsError> {
    let mut text = format!("{HEADER}\n");
    for (receiver, sender, counts) in rows {
        let values: Vec<String> = counts.to_array().iter().map(u64::to_string).collect();
        text.push_str(&format!("{receiver},{sender},{}\n", values.join(",")));
    }
    std::fs::write(path, text).map_err(|source| LinkCountsError::Io {
        path: path.display().to_string(),
        source,
    })
}

pub fn read_link_counts(path: &Path) -> Result<Vec<LinkCountsRow>, LinkCountsError> {
    let text = std::fs::read_to_string(path).map_err(|source| LinkCountsError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut rows = Vec::new();
    for (number, line) in text.lines().enumerate().skip(1) {
        let fields: Option<Vec<u64>> = line.split(',').map(|f| f.parse().ok()).collect();
        let row = fields.and_then(|f| {
            let counts: [u64; 5] = f.get(2..)?.try_into().ok()?;
            Some((
                usize::try_from(f[0]).ok()?,
                usize::try_from(f[1]).ok()?,
                LinkCounts::from_array(counts),
            ))
        });
        rows.push(row.ok_or_else(|| LinkCountsError::Format {
            path: path.display().to_string(),
            line: number + 1,
            text: line.to_string(),
        })?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_come_back_as_written_and_a_bad_line_is_named() {
        let dir = std::env::temp_dir().join(format!("link-counts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("agent-2.network.csv");
        let rows = vec![
            (1, 0, LinkCounts::from_array([3, 4, 5, 6, 7])),
            (1, 2, LinkCounts::from_array([0, 0, 0, 20, 10])),
        ];
        write_link_counts(&path, &rows).expect("written");
        assert_eq!(read_link_counts(&path).expect("read"), rows);
        std::fs::write(&path, format!("{HEADER}\n1,0,3,4\n")).expect("written");
        let error = read_link_counts(&path)
            .expect_err("a short line")
            .to_string();
        assert!(
            error.ends_with(":2: not a line of link counts: `1,0,3,4`"),
            "{error}"
        );
        std::fs::remove_dir_all(&dir).expect("removed");
    }
}
