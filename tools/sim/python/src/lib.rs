//! Python bindings of `dreamflow-sim` (module `dreamflow_sim._native`,
//! wrapped by the `dreamflow_sim` package): the batched environments with
//! numpy arrays in and out, scenario files, and the constants of the map
//! layout. The arrays are copies; stepping runs in Rust with the GIL
//! released (construction, which generates or loads scenarios, holds it).

use dreamflow_sim::batch::{
    BatchConfig, BatchEnv as RustBatch, Outputs, ScenarioSource, STATE_LEN,
};
use dreamflow_sim::episode::{limits, EpisodeConfig, EpisodeSettings, RobotSettings};
use dreamflow_sim::scenario;
use dreamflow_sim::MapSpec;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The scenario source and the episode settings: the explicit ones over a
/// scenario file's over the defaults.
fn source(
    name: &str,
    seed: u64,
    file: Option<&str>,
    explicit: &EpisodeSettings,
) -> PyResult<(ScenarioSource, EpisodeConfig)> {
    let value_error = |e: String| PyValueError::new_err(e);
    if let Some(f) = file {
        return scenario::from_file_with(std::path::Path::new(f), seed, explicit)
            .map(|(s, c)| (ScenarioSource::Fixed(s), c))
            .map_err(|e| value_error(e.to_string()));
    }
    let config = explicit.resolve().map_err(|e| value_error(e.to_string()))?;
    let src = ScenarioSource::by_name_with(name, seed, &config.model).ok_or_else(|| {
        value_error(format!(
            "unknown scenario source `{name}`: training, pits, hallway, maze-easy, maze-hard, training-<density>, pits-<density>"
        ))
    })?;
    Ok((src, config))
}

fn check_density(density: f32) -> PyResult<()> {
    if (0.0..=scenario::MAX_DENSITY).contains(&density) {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "density {density} outside 0..={} boxes per m^2",
            scenario::MAX_DENSITY
        )))
    }
}

/// N environments stepped together (see `docs/simulator.md`).
#[pyclass(module = "dreamflow_sim._native")]
struct BatchEnv {
    inner: RustBatch,
}

fn outputs_dict<'py>(py: Python<'py>, out: &Outputs, n: usize) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (ls, es) = (MapSpec::LOCAL, MapSpec::EXTENDED);
    d.set_item(
        "local",
        PyArray1::from_slice(py, &out.local).reshape([n, ls.rows, ls.cols])?,
    )?;
    d.set_item(
        "extended",
        PyArray1::from_slice(py, &out.extended).reshape([n, es.rows, es.cols])?,
    )?;
    d.set_item(
        "state",
        PyArray1::from_slice(py, &out.state).reshape([n, STATE_LEN])?,
    )?;
    d.set_item("reward", PyArray1::from_slice(py, &out.reward))?;
    d.set_item("done", PyArray1::from_slice(py, &out.done))?;
    d.set_item("success", PyArray1::from_slice(py, &out.success))?;
    d.set_item("collisions", PyArray1::from_slice(py, &out.collisions))?;
    Ok(d)
}

#[pymethods]
impl BatchEnv {
    /// `BatchEnv(envs, seed, density=0.2, source="training", dt=0.02,
    /// occlude_extended=False, file=None, time_limit=None,
    /// success_radius=None, footprint=None, tau_lin=None, tau_ang=None,
    /// acc_lin=None, acc_ang=None, max_speed=None, noise_rel=None,
    /// obstacle_height=None)`; `source` is training, pits or a named
    /// scenario; `file` a scenario YAML used for every episode. The episode
    /// settings default to the scenario file's, else to 20 s, 0.4 m and the
    /// Go2; each has a range (`SETTING_RANGES`), ValueError outside it.
    #[new]
    #[pyo3(signature = (
        envs, seed, density=0.2, source="training", dt=0.02, occlude_extended=false, file=None,
        *, time_limit=None, success_radius=None, footprint=None, tau_lin=None, tau_ang=None,
        acc_lin=None, acc_ang=None, max_speed=None, noise_rel=None, obstacle_height=None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        envs: usize,
        seed: u64,
        density: f32,
        source: &str,
        dt: f32,
        occlude_extended: bool,
        file: Option<&str>,
        time_limit: Option<f32>,
        success_radius: Option<f32>,
        footprint: Option<[f32; 2]>,
        tau_lin: Option<f32>,
        tau_ang: Option<f32>,
        acc_lin: Option<f32>,
        acc_ang: Option<f32>,
        max_speed: Option<[f32; 3]>,
        noise_rel: Option<f32>,
        obstacle_height: Option<f32>,
    ) -> PyResult<Self> {
        let explicit = EpisodeSettings {
            time_limit,
            success_radius,
            robot: RobotSettings {
                footprint,
                tau_lin,
                tau_ang,
                acc_lin,
                acc_ang,
                max_speed,
                noise_rel,
                obstacle_height,
            },
        };
        explicit
            .check()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let mut config = BatchConfig {
            envs,
            seed,
            density,
            dt,
            occlude_extended,
            ..BatchConfig::default()
        };
        // Refuse bad sizes before loading or generating anything.
        RustBatch::check(&config).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let (src, episode) = self::source(source, seed, file, &explicit)?;
        config.source = src;
        config.episode = episode;
        let inner = RustBatch::try_new(config).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Self { inner })
    }

    /// The episode settings in force: a dict with time_limit (s),
    /// success_radius (m), footprint (length, width; m), tau_lin, tau_ang
    /// (s), acc_lin (m/s^2), acc_ang (rad/s^2), max_speed (vx, vy, wz),
    /// noise_rel and obstacle_height (m).
    fn episode_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.inner.config().episode;
        let m = &c.model;
        let d = PyDict::new(py);
        d.set_item("time_limit", c.time_limit)?;
        d.set_item("success_radius", c.success_radius)?;
        d.set_item("footprint", (m.footprint[0], m.footprint[1]))?;
        d.set_item("tau_lin", m.tau_lin)?;
        d.set_item("tau_ang", m.tau_ang)?;
        d.set_item("acc_lin", m.acc_lin)?;
        d.set_item("acc_ang", m.acc_ang)?;
        d.set_item(
            "max_speed",
            (m.max_speed[0], m.max_speed[1], m.max_speed[2]),
        )?;
        d.set_item("noise_rel", m.noise_rel)?;
        d.set_item("obstacle_height", m.obstacle_height)?;
        Ok(d)
    }

    /// Number of environments.
    #[getter]
    fn envs(&self) -> usize {
        self.inner.config().envs
    }

    /// The outputs of the last step (or of the start), as a dict of arrays.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        outputs_dict(py, self.inner.outputs(), self.envs())
    }

    /// Steps every environment under `commands` (float32, shape (envs, 3):
    /// vx, vy, wz) and returns the outputs.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        commands: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.envs();
        if commands.shape() != [n, 3] {
            return Err(PyValueError::new_err(format!(
                "commands must have shape ({n}, 3), got {:?}",
                commands.shape()
            )));
        }
        let cmds = commands
            .as_slice()
            .map_err(|_| PyValueError::new_err("commands must be C-contiguous"))?
            .to_vec();
        let inner = &mut self.inner;
        py.detach(|| {
            inner.step(&cmds);
        });
        outputs_dict(py, self.inner.outputs(), n)
    }

    /// The commands of the privileged baseline driver (planner + pure
    /// pursuit, as `dreamflow sim run` drives) at every environment's
    /// current pose: float32, shape (envs, 3). Each episode's plan is
    /// built on the first call of that episode; zeros where no path exists.
    fn follower_commands<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.envs();
        let mut out = vec![0f32; n * 3];
        let inner = &mut self.inner;
        py.detach(|| inner.follower_commands(&mut out));
        PyArray1::from_vec(py, out).reshape([n, 3])
    }

    /// Sets the obstacle density of episodes started from now on.
    fn set_density(&mut self, density: f32) -> PyResult<()> {
        check_density(density)?;
        self.inner.set_density(density);
        Ok(())
    }

    /// Records of the episodes that ended since the last call: a list of
    /// dicts (env, success, time_s, path, shortest, collisions).
    fn take_records<'py>(&mut self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .take_records()
            .into_iter()
            .map(|(env, r)| {
                let d = PyDict::new(py);
                d.set_item("env", env)?;
                d.set_item("success", r.success)?;
                d.set_item("time_s", r.time_s)?;
                d.set_item("path", r.path)?;
                d.set_item("shortest", r.shortest)?;
                d.set_item("collisions", r.collisions)?;
                Ok(d)
            })
            .collect()
    }

    /// The current scenario of environment `i`: a dict with name, the
    /// height grid (rows along +y, columns along +x), resolution, origin,
    /// start (x, y, yaw) and goal (x, y).
    fn scenario<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        if i >= self.envs() {
            return Err(PyValueError::new_err(format!("no environment {i}")));
        }
        let s = self.inner.scenario(i);
        let d = PyDict::new(py);
        d.set_item("name", &s.name)?;
        d.set_item(
            "heights",
            PyArray1::from_slice(py, &s.world.heights).reshape([s.world.rows, s.world.cols])?,
        )?;
        d.set_item("resolution", s.world.resolution)?;
        d.set_item("origin", (s.world.origin[0], s.world.origin[1]))?;
        d.set_item("start", (s.start.x, s.start.y, s.start.yaw))?;
        d.set_item("goal", (s.goal[0], s.goal[1]))?;
        d.set_item("shortest", s.shortest)?;
        Ok(d)
    }
}

/// The compiled module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<BatchEnv>()?;
    m.add("LOCAL_SHAPE", (MapSpec::LOCAL.rows, MapSpec::LOCAL.cols))?;
    m.add(
        "EXTENDED_SHAPE",
        (MapSpec::EXTENDED.rows, MapSpec::EXTENDED.cols),
    )?;
    m.add("RESOLUTION", MapSpec::LOCAL.resolution)?;
    m.add(
        "STATE_FIELDS",
        ("x", "y", "yaw", "vx", "vy", "wz", "goal_x", "goal_y"),
    )?;
    m.add("SUCCESS_RADIUS", dreamflow_sim::episode::SUCCESS_RADIUS)?;
    m.add("TIME_LIMIT_S", dreamflow_sim::episode::TIME_LIMIT_S)?;
    let ranges = PyDict::new(m.py());
    for l in limits::ALL {
        ranges.set_item(l.key, l.to_string())?;
    }
    m.add("SETTING_RANGES", ranges)?;
    Ok(())
}
