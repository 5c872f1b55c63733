//! The office of the virtual lab as the realistic calibration tests use it:
//! the lab, the host's view, the ADC floors rig.toml implies, and the
//! trajectory errors and bounds every calibration is held against.

#![allow(dead_code)]

use calib::joint::{BoundSensor, GCovariance, JointSensor, bound_with_calibration, whitening};
use calib::paper::SensorStart;
use fixtures::Scenario;
use fixtures::simulate::{Run, Simulation, VirtualLab};
use localize::bound::pose_bound;
use localize::capture::CaptureKind;
use localize::localizer::Localizer;
use localize::noise::{CoilFloors, dft_quantization_rms_lsb};
use localize::solver::SolverOptions;
use localize::truth::rows_to_matrix;
use localize::{CMatrix3, Pose, Sensor};
use nalgebra::Vector3;

/// Noise draws of the trajectory per evaluation. The bounds are on the
/// expected squared error; one draw of the 100 poses estimates it only to
/// about ±10 % (the poses far from the sensors dominate the RMS), half the
/// margin the criteria allow.
pub const DRAWS: u64 = 10;

pub struct Office {
    pub lab: VirtualLab,
    pub host: fixtures::scenario::HostView,
    pub floors: CoilFloors,
}

/// RMS over the trajectory, position (m) and angle (rad).
#[derive(Debug, Clone, Copy, Default)]
pub struct Rms {
    pub position_m: f64,
    pub angle_rad: f64,
}

impl Rms {
    pub fn show(&self) -> String {
        format!(
            "{:.4} cm {:.4}°",
            self.position_m * 100.0,
            self.angle_rad.to_degrees()
        )
    }
}

impl Office {
    /// The office with `points` calibration poses (40 are listed in
    /// office.toml; other counts are drawn from the scenario's seed).
    pub fn new(points: Option<u32>) -> Self {
        let mut scenario = Scenario::office().expect("office scenario");
        if let Some(n) = points {
            scenario.file.calibration.points = n;
            scenario.file.calibration.poses = None;
        }
        let host = scenario.host_view();
        let lsb = 2.0 * host.adc_full_scale_v / 2f64.powi(host.adc_bits as i32);
        let kappa = dft_quantization_rms_lsb(
            host.frequency_hz,
            host.sample_rate_hz,
            host.dft_length as usize,
        );
        let abs = |g: [f64; 2]| g[0].hypot(g[1]);
        let floors = CoilFloors {
            dft_error_v: kappa * lsb,
            amp_gain_abs: [abs(host.sensors[0].amp_gain); 3],
            at_gain_abs: [abs(host.sensors[0].at_gain); 3],
        };
        Self {
            lab: VirtualLab::new(&scenario).expect("lab"),
            host,
            floors,
        }
    }

    pub fn sigma(&self) -> f64 {
        self.lab.sigma_h_a_per_m()
    }

    /// The sensors as rig.toml gives them: position, nominal G (with the
    /// rotation), and the ADC floors where `adc`.
    pub fn starts(&self, adc: bool) -> Vec<SensorStart> {
        self.lab
            .sensors()
            .iter()
            .map(|s| SensorStart {
                address: s.spec.address,
                position_m: s.spec.position_m,
                g_start: s.g_nominal,
                adc: adc.then_some(self.floors),
            })
            .collect()
    }

    pub fn g_true(&self, sim: &Simulation) -> Vec<CMatrix3> {
        self.lab
            .sensors()
            .iter()
            .map(|s| rows_to_matrix(&sim.calibration.truth.g[&s.spec.address.0.to_string()]))
            .collect()
    }

    /// [`DRAWS`] noise draws of the trajectory: the simulation's own
    /// (noise seed `seed`), then others from seeds no calibration uses.
    pub fn trajectories(&self, sim: &Simulation, seed: u64) -> Vec<Run> {
        std::iter::once(sim.trajectory.clone())
            .chain((1..DRAWS).map(|i| {
                self.lab
                    .run(CaptureKind::Trajectory, seed ^ (i << 32), false)
                    .expect("simulates")
            }))
            .collect()
    }

    /// The trajectory localized with `g` from each true pose, weighted by
    /// the ADC floors, saturated sensors left out (as the rig's localizer).
    pub fn localize(&self, runs: &[Run], g: &[CMatrix3]) -> Rms {
        let sensors: Vec<Sensor> = self
            .lab
            .sensors()
            .iter()
            .zip(g)
            .map(|(s, g)| Sensor {
                address: s.spec.address,
                position_m: s.spec.position_m,
                rotation: s.rotation,
                g: *g,
                adc: Some(self.floors),
            })
            .collect();
        let localizer = Localizer {
            sensors,
            moment_am2: self.lab.moment_am2(),
            sigma_a_per_m: self.sigma(),
            options: SolverOptions::default(),
            search_box_m: (Vector3::zeros(), Vector3::from(self.host.room_size_m)),
            consistency_p: 0.0,
            room: None,
        };
        let (mut p, mut a, mut n) = (0.0, 0.0, 0usize);
        for (record, truth) in runs
            .iter()
            .flat_map(|run| run.capture.records.iter().zip(&run.truth.points))
        {
            n += 1;
            let pose: Pose = truth.pose();
            let row = localizer.locate(record, Some(&pose)).expect("locates");
            p += (row.pose.position_m - pose.position_m).norm_squared();
            a += row
                .pose
                .normal
                .dot(&pose.normal)
                .clamp(-1.0, 1.0)
                .acos()
                .powi(2);
        }
        let n = n as f64;
        Rms {
            position_m: (p / n).sqrt(),
            angle_rad: (a / n).sqrt(),
        }
    }

    /// RMS over the trajectory of model.md's CRB, of the bound with the ADC
    /// floors of the paths each point was read through (G known), and of
    /// that bound with the calibration's uncertainty (`sensors` and
    /// `covariance` of a joint or self-calibration).
    pub fn bounds(
        &self,
        runs: &[Run],
        sensors: &[JointSensor],
        covariance: &GCovariance,
    ) -> [Rms; 3] {
        let positions: Vec<Vector3<f64>> = sensors.iter().map(|s| s.position_m).collect();
        let mut sums = [[0.0; 2]; 3];
        let mut n = 0usize;
        for (record, truth) in runs
            .iter()
            .flat_map(|run| run.capture.records.iter().zip(&run.truth.points))
        {
            n += 1;
            let pose = truth.pose();
            let crb =
                pose_bound(&positions, &pose, self.lab.moment_am2(), self.sigma()).expect("bound");
            let bound_sensors: Vec<BoundSensor> = sensors
                .iter()
                .map(|s| {
                    let reading = record.reading(s.address).expect("reading");
                    BoundSensor {
                        address: s.address,
                        position_m: s.position_m,
                        g: s.g,
                        whitening: Some(whitening(
                            &s.g,
                            self.sigma(),
                            &self.floors.floor_v(&reading.path),
                        )),
                    }
                })
                .collect();
            let b = bound_with_calibration(
                &bound_sensors,
                covariance,
                &pose,
                self.lab.moment_am2(),
                self.sigma(),
            )
            .expect("bound");
            for (sum, (p, a)) in sums.iter_mut().zip([
                (crb.position_m, crb.angle_rad),
                (b.known_g.position_m, b.known_g.angle_rad),
                (b.total.position_m, b.total.angle_rad),
            ]) {
                sum[0] += p * p;
                sum[1] += a * a;
            }
        }
        let n = n as f64;
        sums.map(|s| Rms {
            position_m: (s[0] / n).sqrt(),
            angle_rad: (s[1] / n).sqrt(),
        })
    }
}
