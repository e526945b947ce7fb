//! The fleet's vehicles: numbers, make, load and the small differences
//! every real vehicle has (its left/right lean, each bearing's running
//! temperature), and the train sets they are formed into.

use rand::Rng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use wayside_vehicle::{AarNumber, Evn, VehicleNumber};

use super::FleetError;
use super::plan::{FleetPlan, TrainKind, TrainPlan};

/// What a vehicle is, for its geometry and loads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Make {
    EmuCar,
    Locomotive,
    Coach,
    Wagon,
    AarCar,
}

impl Make {
    /// Length over buffers or couplers, m, and the axles' distances from
    /// the front (symmetric, so either end may lead).
    pub(super) fn geometry(self) -> (f64, [f64; 4]) {
        let (length, bogie_centres, wheelbase) = match self {
            Make::EmuCar => (20.2, 14.0, 2.5),
            Make::Locomotive => (19.5, 10.2, 2.8),
            Make::Coach => (26.4, 19.0, 2.5),
            Make::Wagon => (16.5, 11.0, 1.8),
            Make::AarCar => (18.3, 13.0, 1.78),
        };
        let first = (length - bogie_centres - wheelbase) / 2.0;
        (
            length,
            [
                first,
                first + wheelbase,
                first + bogie_centres,
                first + bogie_centres + wheelbase,
            ],
        )
    }

    /// Axle load, t: (tare, highest payload), and the chance a run is
    /// loaded (passenger vehicles always carry some).
    fn loads(self) -> (f64, f64, f64) {
        match self {
            Make::EmuCar => (11.5, 3.0, 1.0),
            Make::Locomotive => (21.0, 0.0, 1.0),
            Make::Coach => (12.0, 2.0, 1.0),
            Make::Wagon => (6.0, 14.0, 0.7),
            Make::AarCar => (8.0, 22.0, 0.7),
        }
    }

    /// The axle load fully loaded, t.
    pub(super) fn full_axle_t(self) -> f64 {
        let (tare, payload, _) = self.loads();
        tare + payload
    }

    pub(super) fn class(self) -> &'static str {
        match self {
            Make::EmuCar | Make::Locomotive => "traction",
            Make::Coach => "hauled_passenger",
            Make::Wagon => "wagon",
            Make::AarCar => "aar_car",
        }
    }
}

/// One vehicle of the fleet.
#[derive(Debug, Clone)]
pub(super) struct Vehicle {
    pub(super) number: VehicleNumber,
    pub(super) make: Make,
    /// Whether its A end leads on an outbound run.
    pub(super) a_leads_out: bool,
    /// Its lasting lean to the left side, a fraction (|L−R|/(L+R)).
    pub(super) lean: f64,
    /// Each bearing's own running temperature against the fleet's, K,
    /// by axle from the A end and side (left, right).
    pub(super) bearing_k: [[f64; 2]; 4],
}

impl Vehicle {
    /// This run's axle load, t.
    pub(super) fn draw_axle_load_t(&self, rng: &mut StdRng) -> f64 {
        let (tare, payload, p_loaded) = self.make.loads();
        let loaded = rng.random::<f64>() < p_loaded;
        match self.make {
            Make::Wagon | Make::AarCar if loaded => tare + payload * rng.random_range(0.75..1.0),
            Make::Wagon | Make::AarCar => tare,
            _ => tare + payload * rng.random::<f64>(),
        }
    }
}

/// A train set: its vehicles (indices into the roster) as formed.
#[derive(Debug, Clone)]
pub(super) struct TrainSet {
    pub(super) name: String,
    pub(super) plan: usize,
    pub(super) vehicles: Vec<usize>,
}

/// The number of vehicles in one set of `p`, locomotives included.
pub(super) fn consist_len(p: &TrainPlan) -> u32 {
    p.cars + locomotives(p.kind)
}

fn locomotives(kind: TrainKind) -> u32 {
    match kind {
        TrainKind::Emu => 0,
        TrainKind::Intercity | TrainKind::Freight => 1,
        TrainKind::AarFreight => 2,
    }
}

/// Numbers vehicles in blocks of a thousand per EVN type prefix.
struct Numbering {
    serial: [u64; 4],
    aar: u32,
}

impl Numbering {
    fn evn(&mut self, make: Make) -> Result<VehicleNumber, FleetError> {
        let (slot, prefix) = match make {
            Make::EmuCar => (0, 94_800_423),
            Make::Locomotive => (1, 91_801_185),
            Make::Coach => (2, 61_802_091),
            _ => (3, 31_806_650),
        };
        let s = self.serial[slot];
        self.serial[slot] += 1;
        let first_eleven = (prefix + s / 1000) * 1000 + s % 1000;
        let evn = Evn::with_check_digit(first_eleven).map_err(|e| FleetError::Number {
            what: first_eleven.to_string(),
            source: e,
        })?;
        Ok(VehicleNumber::Evn(evn))
    }

    fn aar(&mut self, owner: &str) -> Result<VehicleNumber, FleetError> {
        self.aar += 1;
        let n = AarNumber::new(owner, 100_000 + self.aar).map_err(|e| FleetError::Number {
            what: owner.to_string(),
            source: e,
        })?;
        Ok(VehicleNumber::Aar(n))
    }
}

/// Builds every set of every train plan, and its vehicles.
pub(super) fn build(
    plan: &FleetPlan,
    rng: &mut StdRng,
) -> Result<(Vec<Vehicle>, Vec<TrainSet>), FleetError> {
    let mut numbering = Numbering {
        serial: [1; 4],
        aar: 0,
    };
    let lean = Normal::new(0.0, 0.012).expect("a spread");
    let bearing = Normal::new(0.0, 3.0).expect("a spread");
    let mut vehicles = Vec::new();
    let mut sets = Vec::new();
    for (pi, p) in plan.trains.iter().enumerate() {
        for s in 1..=p.sets {
            let mut members = Vec::new();
            let makes = (0..consist_len(p)).map(|i| match p.kind {
                TrainKind::Emu => Make::EmuCar,
                _ if i < locomotives(p.kind) => Make::Locomotive,
                TrainKind::Intercity => Make::Coach,
                TrainKind::Freight => Make::Wagon,
                TrainKind::AarFreight => Make::AarCar,
            });
            for make in makes.collect::<Vec<_>>() {
                let number = match (make, &p.owner) {
                    (Make::AarCar, Some(owner)) => numbering.aar(owner)?,
                    _ => numbering.evn(make)?,
                };
                let mut bearing_k = [[0.0; 2]; 4];
                bearing_k
                    .iter_mut()
                    .flatten()
                    .for_each(|k| *k = bearing.sample(rng));
                members.push(vehicles.len());
                vehicles.push(Vehicle {
                    number,
                    make,
                    a_leads_out: rng.random::<bool>(),
                    lean: lean.sample(rng),
                    bearing_k,
                });
            }
            sets.push(TrainSet {
                name: format!("{}{s}", p.name),
                plan: pi,
                vehicles: members,
            });
        }
    }
    Ok((vehicles, sets))
}
