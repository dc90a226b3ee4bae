//! A grid plate's layout: dots in rows and columns on a plane.

use nalgebra::Vector3;
use serde::Deserialize;

/// A grid plate as configs give it (the scene's hand markers, the rig's tool):
/// `rows` × `cols` dots `pitch_m` apart, columns along `u_axis`, rows along `v_axis`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlateSpec {
    pub rows: usize,
    pub cols: usize,
    pub pitch_m: f64,
    pub u_axis: [f64; 3],
    pub v_axis: [f64; 3],
}

impl PlateSpec {
    /// The dots centred on `centre` ([`plate`]), or what is wrong: the key (of this
    /// table) and why.
    pub fn layout(
        &self,
        centre: Vector3<f64>,
    ) -> Result<Vec<Vector3<f64>>, (&'static str, String)> {
        if !(1..=10).contains(&self.rows) || !(1..=10).contains(&self.cols) {
            return Err((
                "rows",
                format!("{} x {}: rows and cols 1..=10 each", self.rows, self.cols),
            ));
        }
        if !(self.pitch_m.is_finite() && self.pitch_m > 0.0 && self.pitch_m < 0.5) {
            return Err((
                "pitch_m",
                format!("{}: must be in (0, 0.5) m", self.pitch_m),
            ));
        }
        let (u, v) = (Vector3::from(self.u_axis), Vector3::from(self.v_axis));
        let (Some(u), Some(v)) = (u.try_normalize(1e-9), v.try_normalize(1e-9)) else {
            return Err(("u_axis", "u_axis and v_axis must be non-zero".to_owned()));
        };
        if u.dot(&v).abs() > 1e-6 {
            return Err((
                "v_axis",
                format!(
                    "{:?}: must be perpendicular to u_axis {:?}",
                    self.v_axis, self.u_axis
                ),
            ));
        }
        Ok(plate(centre, self.rows, self.cols, self.pitch_m, u, v))
    }
}

/// A grid plate's dots (row-major, rows along `v`, columns along `u`, centred on
/// `centre`, `pitch` apart), in whatever frame the arguments are in: the scene's hand
/// and the calibration rig's tool agree on a plate's layout through this.
pub fn plate(
    centre: Vector3<f64>,
    rows: usize,
    cols: usize,
    pitch: f64,
    u: Vector3<f64>,
    v: Vector3<f64>,
) -> Vec<Vector3<f64>> {
    let mid = |n: usize| (n as f64 - 1.0) / 2.0;
    (0..rows)
        .flat_map(|r| {
            (0..cols).map(move |c| {
                centre + u * ((c as f64 - mid(cols)) * pitch) + v * ((r as f64 - mid(rows)) * pitch)
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_is_centred_row_major_and_pitch_apart() {
        let g = plate(
            Vector3::new(0.0, 0.1, 0.0),
            2,
            3,
            0.03,
            Vector3::x(),
            Vector3::z(),
        );
        assert_eq!(g.len(), 6);
        assert!((g[0] - Vector3::new(-0.03, 0.1, -0.015)).norm() < 1e-12);
        assert!((g[5] - Vector3::new(0.03, 0.1, 0.015)).norm() < 1e-12);
        let mean = g.iter().sum::<Vector3<f64>>() / 6.0;
        assert!((mean - Vector3::new(0.0, 0.1, 0.0)).norm() < 1e-12);
    }
}
