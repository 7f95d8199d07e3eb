//! The number checks that configs and environments share, so that every "must be positive"
//! error is decided and worded in one place. Each returns the first failing field and the
//! reason; callers wrap it in their own error type.

/// The first field that is not a finite number > 0.
pub fn first_not_positive(fields: &[(&'static str, f64)]) -> Option<(&'static str, String)> {
    fields
        .iter()
        .find(|(_, v)| !(v.is_finite() && *v > 0.0))
        .map(|&(name, v)| (name, format!("must be a finite positive number, got {v}")))
}

/// The first field that is not a finite number ≥ 0.
pub fn first_negative(fields: &[(&'static str, f64)]) -> Option<(&'static str, String)> {
    fields
        .iter()
        .find(|(_, v)| !(v.is_finite() && *v >= 0.0))
        .map(|&(name, v)| {
            (
                name,
                format!("must be a finite number, zero or positive, got {v}"),
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_first_failing_field() {
        let f = [("a", 1.0), ("b", 0.0), ("c", f64::NAN)];
        assert_eq!(
            first_not_positive(&f),
            Some(("b", "must be a finite positive number, got 0".into()))
        );
        assert_eq!(
            first_negative(&f),
            Some((
                "c",
                "must be a finite number, zero or positive, got NaN".into()
            ))
        );
        assert_eq!(first_negative(&[("a", 0.0), ("b", 2.0)]), None);
        assert!(first_negative(&[("d", -0.5)]).is_some());
        assert!(first_not_positive(&[("e", f64::INFINITY)]).is_some());
    }
}
