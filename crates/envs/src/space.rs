//! Observation and action spaces.

use std::fmt;

/// A Gymnasium-style space.
#[derive(Debug, Clone, PartialEq)]
pub enum Space {
    /// `{0, 1, ..., n − 1}`.
    Discrete(usize),
    /// A box of `f32` values with per-element bounds (row-major over `shape`).
    Box {
        shape: Vec<usize>,
        low: Vec<f32>,
        high: Vec<f32>,
    },
}

impl Space {
    /// A box with the same bounds everywhere.
    pub fn uniform_box(shape: &[usize], low: f32, high: f32) -> Space {
        let n = shape.iter().product();
        Space::Box {
            shape: shape.to_vec(),
            low: vec![low; n],
            high: vec![high; n],
        }
    }

    /// A box with given per-element bounds.
    pub fn bounded_box(low: Vec<f32>, high: Vec<f32>) -> Space {
        Space::Box {
            shape: vec![low.len()],
            low,
            high,
        }
    }

    /// Number of scalars one element of the space takes (1 for discrete).
    pub fn flat_size(&self) -> usize {
        match self {
            Space::Discrete(_) => 1,
            Space::Box { shape, .. } => shape.iter().product(),
        }
    }

    /// The shape (`[]` for discrete).
    pub fn shape(&self) -> Vec<usize> {
        match self {
            Space::Discrete(_) => vec![],
            Space::Box { shape, .. } => shape.clone(),
        }
    }
}

impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Space::Discrete(n) => write!(f, "Discrete({n})"),
            Space::Box { shape, low, high } => {
                let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
                let same = |v: &[f32]| v.iter().all(|x| *x == v[0]);
                if !low.is_empty() && same(low) && same(high) {
                    write!(f, "Box({}, {}, ({}))", low[0], high[0], dims.join(", "))
                } else {
                    write!(f, "Box(({}))", dims.join(", "))
                }
            }
        }
    }
}
