//! Rail sections and the parameters of the modelled track.

use serde::{Deserialize, Deserializer, Serialize};

use super::{STEEL_E_PA, STEEL_G_PA};

/// Cross-section properties of a rail, for vertical bending and web shear.
///
/// Deserialising keeps the numbers as given; the name is mapped back to a
/// preset's name when it matches one (see [`RailSection::by_name`]) and
/// becomes `"custom"` otherwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RailSection {
    /// Profile designation, e.g. `"60E1"`.
    pub name: &'static str,
    /// Young's modulus, Pa.
    pub e_pa: f64,
    /// Shear modulus, Pa.
    pub g_pa: f64,
    /// Second moment of area for vertical bending (about the horizontal
    /// neutral axis), m⁴.
    pub i_m4: f64,
    /// Second moment of area for lateral bending (about the vertical axis), m⁴.
    pub iz_m4: f64,
    /// Web thickness at the neutral axis, m.
    pub web_m: f64,
    /// First moment of area, about the neutral axis, of the section on one
    /// side of it, m³. This is a model value derived from the profile drawing,
    /// not a figure tabulated by the standards.
    pub q_na_m3: f64,
    /// Mass per metre of rail, kg/m.
    pub mass_kg_m: f64,
    /// Rail height, m.
    pub height_m: f64,
}

/// [`RailSection`] with an owned name, the form it is deserialised through:
/// a `&'static str` field cannot borrow from arbitrary input.
#[derive(Deserialize)]
struct RailSectionOwned {
    name: String,
    e_pa: f64,
    g_pa: f64,
    i_m4: f64,
    iz_m4: f64,
    web_m: f64,
    q_na_m3: f64,
    mass_kg_m: f64,
    height_m: f64,
}

impl<'de> Deserialize<'de> for RailSection {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let r = RailSectionOwned::deserialize(d)?;
        Ok(Self {
            name: RailSection::by_name(&r.name).map_or("custom", |p| p.name),
            e_pa: r.e_pa,
            g_pa: r.g_pa,
            i_m4: r.i_m4,
            iz_m4: r.iz_m4,
            web_m: r.web_m,
            q_na_m3: r.q_na_m3,
            mass_kg_m: r.mass_kg_m,
            height_m: r.height_m,
        })
    }
}

impl RailSection {
    /// EN 13674-1 60E1 (the former UIC 60).
    pub fn uic60e1() -> Self {
        Self {
            name: "60E1",
            e_pa: STEEL_E_PA,
            g_pa: STEEL_G_PA,
            i_m4: 3038e-8,
            iz_m4: 512e-8,
            web_m: 16.5e-3,
            q_na_m3: 225e-6,
            mass_kg_m: 60.21,
            height_m: 0.172,
        }
    }

    /// JIS E 1101 50N.
    pub fn jis50n() -> Self {
        Self {
            name: "50N",
            e_pa: STEEL_E_PA,
            g_pa: STEEL_G_PA,
            i_m4: 1960e-8,
            iz_m4: 322e-8,
            web_m: 15.0e-3,
            q_na_m3: 163e-6,
            mass_kg_m: 50.4,
            height_m: 0.153,
        }
    }

    /// A preset by designation: `"60E1"`, `"50N"` or `"JIS50N"`. Case, spaces,
    /// `-` and `_` are ignored. `None` for anything else.
    pub fn by_name(name: &str) -> Option<Self> {
        let key: String = name
            .chars()
            .filter(|c| !matches!(c, ' ' | '-' | '_'))
            .map(|c| c.to_ascii_uppercase())
            .collect();
        match key.as_str() {
            "60E1" => Some(Self::uic60e1()),
            "50N" | "JIS50N" => Some(Self::jis50n()),
            _ => None,
        }
    }

    /// Engineering shear strain γ (dimensionless) at the neutral axis of the web
    /// for a vertical shear force `v_n` (N): γ = V·Q_NA / (I·t·G).
    pub fn web_shear_strain(&self, v_n: f64) -> f64 {
        v_n * self.q_na_m3 / (self.i_m4 * self.web_m * self.g_pa)
    }
}

/// Output of a crib shear bridge, µV/V.
///
/// The bridge has ±45° gauges on the web neutral axis at two stations A and B
/// of one crib (no sleeper between them), wired as a full bridge so that it
/// reads `GF/4 · (γ_A − γ_B)`, with γ from [`RailSection::web_shear_strain`]
/// for the shear forces `v_a_n` and `v_b_n` (N, sign as in the module doc).
/// A ±45° gauge sees a normal strain of ±γ/2; four such arms, two per station,
/// add up to γ_A − γ_B.
///
/// For 60E1 at GF = 2 this is ≈ 27.8 µV/V per 10 kN of `V_A − V_B`, i.e. per
/// 10 kN of wheel load inside the crib.
pub fn crib_bridge_uvv(v_a_n: f64, v_b_n: f64, rail: &RailSection, gauge_factor: f64) -> f64 {
    gauge_factor / 4.0 * (rail.web_shear_strain(v_a_n) - rail.web_shear_strain(v_b_n)) * 1e6
}

/// Parameters of the modelled length of track (one rail).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackParams {
    /// The rail.
    pub rail: RailSection,
    /// Distance between sleeper centres, m. Must be > 0.
    pub sleeper_spacing_m: f64,
    /// Rail pad stiffness per rail seat, N/m. Must be finite and > 0.
    pub pad_stiffness_n_m: f64,
    /// Sleeper/ballast stiffness per rail seat, N/m. Must be finite and > 0.
    pub ballast_stiffness_n_m: f64,
    /// Number of sleepers modelled (≥ 2). The rail ends, free, at the first
    /// and the last one.
    pub sleepers: usize,
    /// Beam elements per bay (≥ 4).
    pub elements_per_bay: usize,
    /// Position of the first sleeper, m.
    pub first_sleeper_x_m: f64,
}

impl TrackParams {
    /// 60 sleepers, 8 elements per bay, placed so that sleepers stand at
    /// x = 0 and x = `sleeper_spacing_m` and that crib is in the middle of the
    /// modelled length (±18 m at 0.60 m spacing): the site sits far from the
    /// free ends.
    pub fn centred(
        rail: RailSection,
        sleeper_spacing_m: f64,
        pad_stiffness_n_m: f64,
        ballast_stiffness_n_m: f64,
    ) -> Self {
        let sleepers = 60;
        Self {
            rail,
            sleeper_spacing_m,
            pad_stiffness_n_m,
            ballast_stiffness_n_m,
            sleepers,
            elements_per_bay: 8,
            first_sleeper_x_m: -((sleepers / 2 - 1) as f64) * sleeper_spacing_m,
        }
    }

    /// Vertical stiffness of one support, N/m: pad and ballast in series,
    /// 1 / (1/k_pad + 1/k_ballast).
    pub fn support_stiffness_n_m(&self) -> f64 {
        1.0 / (1.0 / self.pad_stiffness_n_m + 1.0 / self.ballast_stiffness_n_m)
    }

    /// Support stiffness smeared over one bay, N/m² (per rail): the foundation
    /// modulus of the equivalent continuous (Winkler) model.
    pub fn equivalent_modulus_n_m2(&self) -> f64 {
        self.support_stiffness_n_m() / self.sleeper_spacing_m
    }
}

impl Default for TrackParams {
    /// 60E1 at 0.60 m spacing, pads 150 MN/m, ballast 80 MN/m per rail seat
    /// (support ≈ 52 MN/m, modulus ≈ 87 MN/m²), laid out as [`TrackParams::centred`].
    fn default() -> Self {
        Self::centred(RailSection::uic60e1(), 0.60, 150e6, 80e6)
    }
}
