//! The Prometheus text exposition the coordinator serves at `/metrics`, read back by benches:
//! [`parse`] into [`Sample`]s, [`value`] of one series, and [`Histogram`]s, whose difference
//! between two scrapes ([`Histogram::since`]) gives the quantiles of one window.

/// One sample line: `name{label="value",…} value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The metric name (with its `_bucket`, `_sum`, `_count` suffix for histograms).
    pub name: String,
    /// The labels, in the order written.
    pub labels: Vec<(String, String)>,
    /// The value.
    pub value: f64,
}

impl Sample {
    /// The value of label `name`, if the sample has it.
    pub fn label(&self, name: &str) -> Option<&str> {
        self.labels.iter().find(|(label, _)| label == name).map(|(_, value)| value.as_str())
    }

    /// `true` when the sample carries every `(label, value)` of `wanted`.
    pub fn matches(&self, wanted: &[(&str, &str)]) -> bool {
        wanted.iter().all(|(label, value)| self.label(label) == Some(*value))
    }
}

/// Every sample of `text`; comments, blank lines and lines that do not parse are skipped.
pub fn parse(text: &str) -> Vec<Sample> {
    text.lines().filter_map(parse_line).collect()
}

fn parse_line(line: &str) -> Option<Sample> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return None;
    }
    let name_end = line.find(|c: char| c == '{' || c.is_whitespace())?;
    let name = line[..name_end].to_owned();
    let mut rest = &line[name_end..];
    let mut labels = Vec::new();
    if let Some(mut inner) = rest.strip_prefix('{') {
        loop {
            inner = inner.trim_start_matches(|c: char| c == ',' || c.is_whitespace());
            if let Some(after) = inner.strip_prefix('}') {
                rest = after;
                break;
            }
            let (label, after_eq) = inner.split_once('=')?;
            let quoted = after_eq.strip_prefix('"')?;
            let mut chars = quoted.char_indices();
            let mut value = String::new();
            // Byte offset in `quoted` just past the closing quote.
            let end = loop {
                let (at, c) = chars.next()?;
                match c {
                    '"' => break at + 1,
                    '\\' => {
                        let (_, escaped) = chars.next()?;
                        value.push(if escaped == 'n' { '\n' } else { escaped });
                    }
                    other => value.push(other),
                }
            };
            labels.push((label.trim().to_owned(), value));
            inner = &quoted[end..];
        }
    }
    let value = parse_value(rest.split_whitespace().next()?)?;
    Some(Sample { name, labels, value })
}

fn parse_value(text: &str) -> Option<f64> {
    match text {
        "+Inf" | "Inf" => Some(f64::INFINITY),
        "-Inf" => Some(f64::NEG_INFINITY),
        _ => text.parse().ok(),
    }
}

/// The sum of the samples named `name` that carry every label of `labels` (a bare name with
/// no labels sums every label set); `None` when there is none.
pub fn value(samples: &[Sample], name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    let mut matching = samples.iter().filter(|s| s.name == name && s.matches(labels)).peekable();
    matching.peek()?;
    Some(matching.map(|s| s.value).sum())
}

/// The distinct values of label `label` among the samples named `name`, in order of first
/// appearance.
pub fn label_values(samples: &[Sample], name: &str, label: &str) -> Vec<String> {
    let mut values: Vec<String> = Vec::new();
    for sample in samples.iter().filter(|s| s.name == name) {
        if let Some(value) = sample.label(label)
            && !values.iter().any(|v| v == value)
        {
            values.push(value.to_owned());
        }
    }
    values
}

/// A cumulative histogram: `name_bucket{le=…}`, `name_sum`, `name_count`.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    /// `(le, cumulative count)`, by increasing `le` (the last one is usually `+Inf`).
    pub buckets: Vec<(f64, f64)>,
    /// Sum of the observations.
    pub sum: f64,
    /// Number of observations.
    pub count: f64,
}

impl Histogram {
    /// The histogram `name` restricted to the samples carrying `labels` (e.g.
    /// `[("stage", "queue")]`); `None` when it has no bucket.
    pub fn from_samples(
        samples: &[Sample],
        name: &str,
        labels: &[(&str, &str)],
    ) -> Option<Histogram> {
        let bucket_name = format!("{name}_bucket");
        let mut buckets: Vec<(f64, f64)> = samples
            .iter()
            .filter(|s| s.name == bucket_name && s.matches(labels))
            .filter_map(|s| Some((parse_value(s.label("le")?)?, s.value)))
            .collect();
        if buckets.is_empty() {
            return None;
        }
        buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
        let sum = value(samples, &format!("{name}_sum"), labels).unwrap_or(0.0);
        let count = value(samples, &format!("{name}_count"), labels)
            .unwrap_or_else(|| buckets.last().map_or(0.0, |b| b.1));
        Some(Histogram { buckets, sum, count })
    }

    /// What was observed after `earlier` (a scrape of the same histogram), bucket by bucket.
    /// Counts are cumulative, so a bound missing from `earlier` takes the count of its next
    /// lower bound there (0 below the first).
    pub fn since(&self, earlier: &Histogram) -> Histogram {
        let before = |le: f64| {
            earlier
                .buckets
                .iter()
                .filter(|(other, _)| *other <= le)
                .map(|(_, n)| *n)
                .fold(0.0, f64::max)
        };
        Histogram {
            buckets: self.buckets.iter().map(|&(le, n)| (le, (n - before(le)).max(0.0))).collect(),
            sum: self.sum - earlier.sum,
            count: (self.count - earlier.count).max(0.0),
        }
    }

    /// The `q` quantile (0 ..= 1), interpolated linearly inside its bucket as Prometheus's
    /// `histogram_quantile` does (the first bucket from 0); in the `+Inf` bucket, the largest
    /// finite bound. `None` with no observation.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let total = self.buckets.last()?.1;
        if total <= 0.0 {
            return None;
        }
        let rank = q.clamp(0.0, 1.0) * total;
        let mut lower = (0.0, 0.0);
        for &(le, count) in &self.buckets {
            if count >= rank && count > lower.1 {
                if le.is_infinite() {
                    return Some(lower.0);
                }
                let share = (rank - lower.1) / (count - lower.1);
                return Some(lower.0 + (le - lower.0) * share);
            }
            lower = (if le.is_finite() { le } else { lower.0 }, count);
        }
        Some(lower.0)
    }

    /// The mean observation, `sum / count`.
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0.0).then(|| self.sum / self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = r#"# HELP fleet_poses_ingested_total Odometry poses received from robots.
# TYPE fleet_poses_ingested_total counter
fleet_poses_ingested_total 1200
fleet_goals_total{outcome="accepted"} 3
fleet_goals_total{outcome="succeeded"} 2
odd{a="x,\"y\"}",b="2"} 7 1700000000000
fleet_stream_stage_seconds_bucket{stage="queue",le="0.001"} 10
fleet_stream_stage_seconds_bucket{stage="queue",le="0.002"} 30
fleet_stream_stage_seconds_bucket{stage="queue",le="+Inf"} 40
fleet_stream_stage_seconds_sum{stage="queue"} 0.07
fleet_stream_stage_seconds_count{stage="queue"} 40
fleet_stream_stage_seconds_bucket{stage="send",le="0.001"} 5
fleet_stream_stage_seconds_bucket{stage="send",le="+Inf"} 5
fleet_stream_stage_seconds_sum{stage="send"} 0.001
fleet_stream_stage_seconds_count{stage="send"} 5
"#;

    #[test]
    fn parses_values_labels_and_escapes() {
        let samples = parse(TEXT);
        assert_eq!(value(&samples, "fleet_poses_ingested_total", &[]), Some(1200.0));
        assert_eq!(value(&samples, "fleet_goals_total", &[]), Some(5.0));
        assert_eq!(value(&samples, "fleet_goals_total", &[("outcome", "succeeded")]), Some(2.0));
        assert_eq!(value(&samples, "missing", &[]), None);
        let odd = samples.iter().find(|s| s.name == "odd").expect("odd parsed");
        assert_eq!(odd.label("a"), Some("x,\"y\"}"));
        assert_eq!(odd.label("b"), Some("2"));
        assert_eq!(odd.value, 7.0);
        assert_eq!(
            label_values(&samples, "fleet_stream_stage_seconds_bucket", "stage"),
            ["queue", "send"]
        );
    }

    #[test]
    fn histogram_quantiles_interpolate_inside_buckets() {
        let samples = parse(TEXT);
        let queue =
            Histogram::from_samples(&samples, "fleet_stream_stage_seconds", &[("stage", "queue")])
                .expect("queue histogram");
        assert_eq!(queue.count, 40.0);
        // Rank 20 of 40 is halfway through the (0.001, 0.002] bucket.
        assert!((queue.quantile(0.5).expect("p50") - 0.0015).abs() < 1e-12);
        // Rank 5 is halfway through the first bucket, from 0.
        assert!((queue.quantile(0.125).expect("p12.5") - 0.0005).abs() < 1e-12);
        // In the +Inf bucket: the largest finite bound.
        assert_eq!(queue.quantile(0.99), Some(0.002));
        assert!((queue.mean().expect("mean") - 0.07 / 40.0).abs() < 1e-12);
    }

    #[test]
    fn histogram_difference_is_the_window() {
        let before = Histogram {
            buckets: vec![(0.001, 10.0), (f64::INFINITY, 10.0)],
            sum: 0.005,
            count: 10.0,
        };
        let after = Histogram {
            buckets: vec![(0.001, 10.0), (0.01, 20.0), (f64::INFINITY, 20.0)],
            sum: 0.055,
            count: 20.0,
        };
        let window = after.since(&before);
        assert_eq!(window.buckets, vec![(0.001, 0.0), (0.01, 10.0), (f64::INFINITY, 10.0)]);
        assert_eq!(window.count, 10.0);
        assert!((window.mean().expect("mean") - 0.005).abs() < 1e-12);
        // All ten in (0.001, 0.01]: the median is halfway.
        assert!((window.quantile(0.5).expect("p50") - 0.0055).abs() < 1e-12);
        let empty = before.since(&before);
        assert_eq!(empty.quantile(0.5), None);
        assert_eq!(empty.mean(), None);
    }
}
