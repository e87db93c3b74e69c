//! Small helpers shared by the integration tests.
#![allow(dead_code)]

pub fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol,
        "{what}: {a} vs {b} (tolerance {tol})"
    );
}
