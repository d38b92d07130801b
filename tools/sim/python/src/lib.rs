//! Python bindings of `dreamflow-sim` (module `dreamflow_sim._native`,
//! wrapped by the `dreamflow_sim` package): the batched environments with
//! numpy arrays in and out, scenario files, and the constants of the map
//! layout. The arrays are copies; stepping runs in Rust with the GIL
//! released (construction, which generates or loads scenarios, holds it).

use dreamflow_sim::batch::{
    BatchConfig, BatchEnv as RustBatch, Outputs, ScenarioSource, MAX_DT, MAX_ENVS, STATE_LEN,
};
use dreamflow_sim::scenario;
use dreamflow_sim::MapSpec;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn source(name: &str, seed: u64, file: Option<&str>) -> PyResult<ScenarioSource> {
    if let Some(f) = file {
        return scenario::from_file(std::path::Path::new(f), seed)
            .map(ScenarioSource::Fixed)
            .map_err(|e| PyValueError::new_err(e.to_string()));
    }
    ScenarioSource::by_name(name, seed).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown scenario source `{name}`: training, pits, hallway, maze-easy, maze-hard, training-<density>, pits-<density>"
        ))
    })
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
    /// occlude_extended=False, file=None)`; `source` is training, pits or a
    /// named scenario; `file` a scenario YAML used for every episode.
    #[new]
    #[pyo3(signature = (envs, seed, density=0.2, source="training", dt=0.02, occlude_extended=false, file=None))]
    fn new(
        envs: usize,
        seed: u64,
        density: f32,
        source: &str,
        dt: f32,
        occlude_extended: bool,
        file: Option<&str>,
    ) -> PyResult<Self> {
        if !(1..=MAX_ENVS).contains(&envs) {
            return Err(PyValueError::new_err(format!(
                "envs must be 1 to {MAX_ENVS}, got {envs}"
            )));
        }
        if !(dt > 0.0 && dt <= MAX_DT) {
            return Err(PyValueError::new_err(format!(
                "dt must be in (0, {MAX_DT}] s, got {dt}"
            )));
        }
        check_density(density)?;
        let src = self::source(source, seed, file)?;
        Ok(Self {
            inner: RustBatch::new(BatchConfig {
                envs,
                seed,
                density,
                source: src,
                dt,
                occlude_extended,
            }),
        })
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
    Ok(())
}
