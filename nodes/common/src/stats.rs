//! Order statistics of measurements.

/// The `q`-quantile (nearest rank, `q` in [0, 1]) of values sorted in increasing order; `None`
/// when there are none.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let k = (last as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted.get(k).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_picks_the_closest_element() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(nearest_rank(&v, 0.0), Some(1.0));
        assert_eq!(nearest_rank(&v, 0.5), Some(3.0));
        assert_eq!(nearest_rank(&v, 0.99), Some(5.0));
        assert_eq!(nearest_rank(&v, 0.3), Some(2.0));
        assert_eq!(nearest_rank(&v, 2.0), Some(5.0), "q is clamped");
        assert_eq!(nearest_rank(&[], 0.5), None);
    }
}
