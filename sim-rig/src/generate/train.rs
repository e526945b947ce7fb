//! The train: its axles and wheels as the simulation drives them, with the
//! curving forces and the impact pattern of every flat wheel.

use wayside_types::config::{SiteConfig, TravelDirection};
use wayside_types::units::{Rail, STANDARD_GRAVITY, Side};

use super::GenerateError;
use super::impact::{Drive, ImpactPattern, impact_pattern};
use super::ride_loads::{DynamicLoad, RideWorld, Side as RideSide};
use crate::contact::{Flat, FlatShape};
use crate::scenario::{Curve, HotSpot, Identity, ResolvedVehicle};

#[derive(Debug, Clone)]
pub(super) struct SimWheel {
    pub(super) rail: Rail,
    pub(super) side: Side,
    pub(super) vertical_n: f64,
    pub(super) lateral_n: f64,
    pub(super) impact: Option<ImpactPattern>,
    /// The load's variation over the site under the scenario's `[ride]`.
    pub(super) dynamic: Option<DynamicLoad>,
    pub(super) flat: Option<(f64, String, f64)>,
    pub(super) box_k: f64,
    pub(super) hot_wheel_k: Option<f64>,
    pub(super) spike: Option<(f64, f64, Option<f64>)>, // (peak N, duration s, centre m)
}

#[derive(Debug, Clone)]
pub(super) struct SimAxle {
    pub(super) offset_m: f64,
    pub(super) vehicle: u32,
    pub(super) bogie: u32,
    pub(super) diameter_m: f64,
    pub(super) wheels: [SimWheel; 2],
}

/// Where a wheel is in the train: vehicle (1-based in the consist), axle
/// (1-based in the vehicle) and side, as the scenario names its faults.
#[derive(Debug, Clone, Copy)]
pub(super) struct WheelAt {
    pub(super) vehicle: u32,
    pub(super) axle: u32,
    pub(super) side: Side,
}

fn side_from(s: &str) -> Side {
    if s == "left" { Side::Left } else { Side::Right }
}

fn run_value(values: &[f64], run: u32) -> f64 {
    values
        .get(run as usize)
        .or_else(|| values.first())
        .copied()
        .unwrap_or(0.0)
}

/// A vehicle's place in the train.
#[derive(Debug, Clone)]
pub(super) struct VehicleLayout {
    /// 1-based in the consist.
    pub(super) index: u32,
    pub(super) label: String,
    /// 1-based in the train.
    pub(super) first_axle: u32,
    pub(super) axle_count: u32,
    pub(super) length_m: f64,
    /// Distance of its leading end behind the train's front, m.
    pub(super) front_m: f64,
    pub(super) identity: Identity,
}

/// Builds the axles of the train for one run.
#[allow(clippy::too_many_arguments)]
pub(super) fn build_axles(
    consist: &[ResolvedVehicle],
    site: &SiteConfig,
    direction: TravelDirection,
    speed_mps: f64,
    curve: Option<&Curve>,
    run: u32,
    bandwidth_hz: f64,
    ride: Option<&RideWorld>,
) -> Result<(Vec<SimAxle>, Vec<VehicleLayout>), GenerateError> {
    let left_rail = site.site.left_rail(direction);
    let mut axles = Vec::new();
    let mut vehicles = Vec::new();
    let mut front = 0.0;
    let mut bogie_no = 0u32;
    let curving = curve.map(|c| Curving::new(c, site, left_rail, speed_mps));
    let track = super::site_model::dynamic_track(site);
    for (vi, v) in consist.iter().enumerate() {
        let vi = vi as u32 + 1;
        let apb = v.axles_per_bogie as usize;
        let bogie_len = v.wheelbase_m * (apb - 1) as f64;
        let overhang = (v.length_m - v.bogie_centres_m - bogie_len) / 2.0;
        let mut local = Vec::new();
        for b in 0..2 {
            let start = overhang + b as f64 * v.bogie_centres_m;
            for k in 0..apb {
                local.push(start + k as f64 * v.wheelbase_m);
            }
        }
        let first = axles.len() as u32 + 1;
        let forces: Vec<([f64; 2], [f64; 2])> = (0..local.len())
            .map(|k| {
                let mut loads_n = [v.wheel_loads_kn[k][0] * 1e3, v.wheel_loads_kn[k][1] * 1e3];
                let mut lateral_n = [v.lateral_kn * 1e3; 2];
                if let Some(c) = &curving {
                    c.apply(k % apb == 0, &mut loads_n, &mut lateral_n);
                }
                (loads_n, lateral_n)
            })
            .collect();
        let mut dynamic = match ride {
            Some(world) => ride_vehicle(
                world,
                v,
                vi,
                &local,
                &forces,
                (direction, left_rail),
                speed_mps,
            )?,
            None => vec![[None, None]; local.len()],
        };
        for (k, x) in local.iter().enumerate() {
            let bogie = bogie_no + 1 + (k / apb) as u32;
            let axle_in_vehicle = k as u32 + 1;
            let (loads_n, lateral_n) = forces[k];
            let mut wheels = Vec::with_capacity(2);
            for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
                let at = WheelAt {
                    vehicle: vi,
                    axle: axle_in_vehicle,
                    side,
                };
                let rail = if side == Side::Left {
                    left_rail
                } else {
                    left_rail.other()
                };
                let forces_n = (loads_n[si], lateral_n[si]);
                let drive = Drive {
                    speed_mps,
                    bandwidth_hz,
                    track: &track,
                    model: site.track.flat_contact_model,
                };
                let mut w = sim_wheel(v, at, rail, forces_n, run, drive)?;
                w.dynamic = dynamic[k][si].take();
                wheels.push(w);
            }
            // Index wheels by rail: [A, B].
            let (wa, wb) = if wheels[0].rail == Rail::A {
                (wheels[0].clone(), wheels[1].clone())
            } else {
                (wheels[1].clone(), wheels[0].clone())
            };
            axles.push(SimAxle {
                offset_m: front + x,
                vehicle: vi,
                bogie,
                diameter_m: v.wheel_diameter_m,
                wheels: [wa, wb],
            });
        }
        bogie_no += 2;
        vehicles.push(VehicleLayout {
            index: vi,
            label: v.label.clone(),
            first_axle: first,
            axle_count: local.len() as u32,
            length_m: v.length_m,
            front_m: front,
            identity: v.identity,
        });
        front += v.length_m;
    }
    Ok((axles, vehicles))
}

/// The rides of vehicle `v` (number `vi`), one per rail: each axle's
/// `[left, right]` dynamic loads. `forces` are the axles' static (vertical,
/// lateral) forces by side, `local` their positions behind the vehicle's
/// front.
fn ride_vehicle(
    world: &RideWorld,
    v: &ResolvedVehicle,
    vi: u32,
    local: &[f64],
    forces: &[([f64; 2], [f64; 2])],
    (direction, left_rail): (TravelDirection, Rail),
    speed_mps: f64,
) -> Result<Vec<[Option<DynamicLoad>; 2]>, GenerateError> {
    let mut out = vec![[None, None]; local.len()];
    for si in 0..2 {
        let rail = if si == 0 {
            left_rail
        } else {
            left_rail.other()
        };
        let loads: Vec<f64> = forces.iter().map(|(l, _)| l[si]).collect();
        let side = RideSide {
            rail,
            axles_m: local,
            loads_n: &loads,
        };
        let rode = world
            .ride_side(v, &side, direction.sign(), speed_mps)
            .map_err(|source| GenerateError::Ride {
                vehicle: vi,
                rail,
                source,
            })?;
        for (k, d) in rode.into_iter().enumerate() {
            out[k][si] = Some(d);
        }
    }
    Ok(out)
}

/// Quasi-static curving of one axle (the fleet simulator's too).
pub(crate) struct Curving<'a> {
    curve: &'a Curve,
    /// The rail under the train's left wheels.
    left_rail: Rail,
    /// Net lateral acceleration (cant deficiency), m/s².
    a_ny: f64,
    /// Distance between the wheels' contact points, m.
    contact_base: f64,
}

impl<'a> Curving<'a> {
    fn new(curve: &'a Curve, site: &SiteConfig, left_rail: Rail, speed_mps: f64) -> Self {
        Curving::with_gauge(curve, site.track.gauge_m, left_rail, speed_mps)
    }

    /// On track of gauge `gauge_m`, the train's left wheels over `left_rail`.
    pub(crate) fn with_gauge(
        curve: &'a Curve,
        gauge_m: f64,
        left_rail: Rail,
        speed_mps: f64,
    ) -> Self {
        let contact_base = gauge_m + 0.07;
        let a_ny = speed_mps * speed_mps / curve.radius_m
            - STANDARD_GRAVITY * (curve.cant_mm / 1000.0) / contact_base;
        Curving {
            curve,
            left_rail,
            a_ny,
            contact_base,
        }
    }

    /// Moves load to the outer wheel and puts the net lateral force on the
    /// flanges, on `[left, right]` wheel forces in N.
    pub(crate) fn apply(&self, leading: bool, loads_n: &mut [f64; 2], lateral_n: &mut [f64; 2]) {
        let c = self.curve;
        let a_ny = self.a_ny;
        let w = loads_n[0] + loads_n[1];
        let outer = if c.outer_rail == "A" {
            Rail::A
        } else {
            Rail::B
        };
        let outer_side = if self.left_rail == outer { 0 } else { 1 };
        let inner_side = 1 - outer_side;
        let transfer = w * a_ny / STANDARD_GRAVITY * c.cg_height_m / self.contact_base;
        loads_n[outer_side] += transfer;
        loads_n[inner_side] -= transfer;
        let sum_y = w * a_ny / STANDARD_GRAVITY;
        if leading {
            // The flanging leading axle: the outer flange carries the
            // net force plus the inner wheel's saturated creep force.
            let creep = c.friction * loads_n[inner_side].max(0.0);
            lateral_n[outer_side] += sum_y + creep;
            lateral_n[inner_side] += creep;
        } else {
            lateral_n[outer_side] += sum_y / 2.0;
            lateral_n[inner_side] -= sum_y / 2.0;
        }
    }
}

/// The wheel `at` of vehicle `v` on `rail`, with its (vertical, lateral)
/// forces in N, its faults in run `run`, and its flat's impact pattern as
/// `drive` says.
fn sim_wheel(
    v: &ResolvedVehicle,
    at: WheelAt,
    rail: Rail,
    (vertical_n, lateral_n): (f64, f64),
    run: u32,
    drive: Drive<'_>,
) -> Result<SimWheel, GenerateError> {
    let here = |axle: u32, side: &str| axle == at.axle && side_from(side) == at.side;
    let flat = v.flats.iter().find(|f| here(f.axle, &f.side));
    let (impact, flat_info) = match flat {
        Some(f) => {
            let shape = if f.shape == "worn" {
                FlatShape::Worn
            } else {
                FlatShape::Fresh
            };
            let flat = Flat {
                length_m: f.length_mm / 1000.0,
                shape,
                angle_rad: f.angle_deg.to_radians(),
            };
            let pattern = impact_pattern(&flat, v, vertical_n, drive, at)?;
            let depth = flat.depth_m(v.wheel_diameter_m) * 1000.0;
            (Some(pattern), Some((f.length_mm, f.shape.clone(), depth)))
        }
        None => (None, None),
    };
    let hot = |list: &[HotSpot]| {
        list.iter()
            .find(|h| here(h.axle, &h.side))
            .map(|h| run_value(&h.above_ambient_k, run))
    };
    let spike = v
        .lateral_spikes
        .iter()
        .find(|s| here(s.axle, &s.side))
        .map(|s| (s.peak_kn * 1e3, s.duration_ms / 1000.0, s.at_m));
    Ok(SimWheel {
        rail,
        side: at.side,
        vertical_n,
        lateral_n,
        impact,
        dynamic: None,
        flat: flat_info,
        box_k: hot(&v.hot_boxes).unwrap_or(v.box_above_ambient_k),
        hot_wheel_k: hot(&v.hot_wheels),
        spike,
    })
}
