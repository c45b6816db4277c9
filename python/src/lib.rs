//! `trav` for Python: the engines of the `trav` CLI on NumPy arrays.
//!
//! ```python
//! import numpy as np, trav
//! scan = trav.read_scan("data/semantickitti/sequences/00/velodyne/000000.bin")
//! probs, labels = trav.Model().infer(scan["points"])
//! ```
//!
//! Every function wraps the `trav-host` code the CLI runs (`trav_host::pipeline`, the run
//! path the CLI, this package and the ROS 2 node share; `trav_host::io`, `trav_core::grid`),
//! so results equal the CLI's bit for bit. Inference and feature computation release the GIL.

mod batch;
mod ros;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use trav_core::Point;
use trav_core::preprocess::PreprocessConfig;
use trav_host::pipeline::{Network, resolve_model};
use trav_host::threads::Threads;

fn err(e: anyhow::Error) -> PyErr {
    PyRuntimeError::new_err(format!("{e:#}"))
}

/// Rows of an `(N, >= 3)` float32 array as points (columns 0, 1, 2 = x, y, z).
fn points_of(a: &PyReadonlyArray2<'_, f32>) -> PyResult<Vec<Point>> {
    let v = a.as_array();
    if v.ncols() < 3 {
        return Err(PyValueError::new_err(format!(
            "points must have shape (N, >= 3) (x, y, z first), got {:?}",
            v.shape()
        )));
    }
    Ok(v.rows()
        .into_iter()
        .map(|r| Point::new(r[0], r[1], r[2]))
        .collect())
}

/// `(probs, labels)` of [`Model::infer`].
type Inferred<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<u8>>);

/// Points as an `(N, 3)` float32 array.
fn points_array<'py>(py: Python<'py>, pts: &[Point]) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let flat: Vec<f32> = pts.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    flat.into_pyarray(py)
        .reshape([pts.len(), 3])
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// A loaded network: `Model()` is the shipped model on the int8 core (what `trav infer`
/// runs); `Model(engine="float")` the float reference network; `model=` another
/// checkpoint (`.safetensors` / `.pth`, with its card and, for int8, its `.calib.json`), or
/// a model card (`.json`, e.g. `models/minkunet34c_v0.5.json`: its weights, voxel size,
/// threshold and calibration).
#[pyclass(frozen, module = "trav")]
struct Model {
    net: Network,
    voxel: f64,
    pre: PreprocessConfig,
    exec: Threads,
    path: PathBuf,
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (engine = "int8", model = None, threshold = None, voxel = None, threads = None, arch = None))]
    fn new(
        py: Python<'_>,
        engine: &str,
        model: Option<PathBuf>,
        threshold: Option<f32>,
        voxel: Option<f64>,
        threads: Option<usize>,
        arch: Option<&str>,
    ) -> PyResult<Self> {
        let run = resolve_model(model.as_deref(), voxel, threshold).map_err(err)?;
        let engine = engine.to_owned();
        let arch = arch.map(str::to_owned);
        let net = py
            .detach(|| Network::for_run(&engine, &run, arch.as_deref()))
            .map_err(err)?;
        Ok(Self {
            net,
            voxel: run.voxel,
            pre: PreprocessConfig::default(),
            exec: threads.map_or_else(Threads::all_cores, Threads::new),
            path: run.model,
        })
    }

    /// `"int8"` or `"float"`.
    #[getter]
    fn engine(&self) -> &'static str {
        self.net.engine()
    }

    /// Probability at or above which a point is traversable.
    #[getter]
    fn threshold(&self) -> f32 {
        self.net.threshold()
    }

    /// Voxel size, metres.
    #[getter]
    fn voxel(&self) -> f64 {
        self.voxel
    }

    /// The checkpoint's path.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// Per-point traversability of one scan, an `(N, >= 3)` float32 array: `(probs, labels)`,
    /// float32 probabilities (NaN for dropped points) and uint8 labels (1 traversable, 0
    /// not, 255 dropped), exactly as `trav infer` writes them. Releases the GIL.
    fn infer<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Inferred<'py>> {
        let pts = points_of(&points)?;
        let p = py
            .detach(|| self.net.predict(&pts, &self.pre, self.voxel, &self.exec))
            .map_err(err)?;
        Ok((p.probs.into_pyarray(py), p.labels.into_pyarray(py)))
    }

    fn __repr__(&self) -> String {
        format!(
            "trav.Model(engine={:?}, model={:?}, voxel={}, threshold={})",
            self.net.engine(),
            self.path.display().to_string(),
            self.voxel,
            self.net.threshold()
        )
    }
}

/// Per-point features `(n_z, Z)` of an `(N, >= 3)` float32 scan as an `(N, 2)` float32
/// array, NaN rows for dropped points (what `trav features` writes). Releases the GIL.
#[pyfunction]
fn features<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = points_of(&points)?;
    let (f, _, _) = py
        .detach(|| trav_host::pipeline::preprocess::preprocess(&pts, &PreprocessConfig::default()))
        .map_err(err)?;
    let n = f.len();
    let flat: Vec<f32> = f.into_iter().flatten().collect();
    flat.into_pyarray(py)
        .reshape([n, 2])
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// The planner's occupancy grid (`nav_msgs/OccupancyGrid` values: percent occupied, -1
/// unknown) of a scan and its `infer` result, as a `(cells, cells)` int8 array, row 0 at the
/// lowest y, centred on the sensor (what `trav infer --grid` writes as a map).
#[pyfunction]
#[pyo3(signature = (points, probs, labels, resolution = 0.2, cells = 460, max_z = f32::INFINITY))]
fn occupancy_grid<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f32>,
    probs: PyReadonlyArray1<'py, f32>,
    labels: PyReadonlyArray1<'py, u8>,
    resolution: f32,
    cells: u32,
    max_z: f32,
) -> PyResult<Bound<'py, PyArray2<i8>>> {
    let pts = points_of(&points)?;
    // infer's probabilities are u8 / 255 (int8) or the float network's: back to u8.
    let p8 = trav_host::pipeline::network::probs_to_u8(
        &probs.as_array().iter().copied().collect::<Vec<_>>(),
    );
    let labels = labels.as_array().to_vec();
    let c = trav_core::grid::GridConfig {
        max_z,
        ..trav_core::grid::GridConfig::centred(resolution, cells)
    };
    let mut grid = vec![0i8; c.cells()];
    trav_core::grid::occupancy(&pts[..], &p8, &labels, &c, &mut grid)
        .map_err(|e| PyValueError::new_err(format!("occupancy grid: {e}")))?;
    grid.into_pyarray(py)
        .reshape([c.height as usize, c.width as usize])
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// Reads a scan (`.bin` KITTI / RELLIS-3D, `.ply`, `.pcd`) as the CLI does: a dict with
/// `points` `(N, 3)` float32, `intensity` `(N,)` float32 or None, `labels` `(N,)` uint32
/// (raw semantic ids, found beside the scan in the SemanticKITTI / RELLIS-3D layouts) or None.
#[pyfunction]
fn read_scan<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let s = py.detach(|| trav_host::io::read_scan(&path)).map_err(err)?;
    let d = PyDict::new(py);
    d.set_item("points", points_array(py, &s.points)?)?;
    d.set_item("intensity", s.intensity.map(|v| v.into_pyarray(py)))?;
    d.set_item("labels", s.labels.map(|v| v.into_pyarray(py)))?;
    Ok(d)
}

/// The `sensor_msgs/msg/PointCloud2` messages of a topic of a ROS 2 bag (`.mcap`), in bag
/// order: a list of dicts with `points` `(N, 3)` float32 (row-major, NaN points kept, as
/// `trav infer BAG` reads them), `sec`, `nanosec`, `frame_id` and `log_time` (ns).
#[pyfunction]
fn read_bag<'py>(py: Python<'py>, path: PathBuf, topic: &str) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let mut out = Vec::new();
    let msgs = trav_host::io::bag::messages(&path).map_err(err)?;
    for m in msgs {
        let m = m.map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        if m.channel.topic != topic {
            continue;
        }
        let c = trav_host::io::ros2::PointCloud2::from_cdr(&m.data).map_err(err)?;
        let pts = c.points().map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("points", points_array(py, &pts)?)?;
        d.set_item("sec", c.header.sec)?;
        d.set_item("nanosec", c.header.nanosec)?;
        d.set_item("frame_id", c.header.frame_id)?;
        d.set_item("log_time", m.log_time)?;
        out.push(d);
    }
    Ok(out)
}

/// The traversability engine of `trav` (LiDAR, Santo et al.).
#[pymodule(name = "trav")]
fn trav_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(features, m)?)?;
    m.add_function(wrap_pyfunction!(occupancy_grid, m)?)?;
    m.add_function(wrap_pyfunction!(read_scan, m)?)?;
    m.add_function(wrap_pyfunction!(read_bag, m)?)?;
    m.add("LABEL_TRAVERSABLE", 1u8)?;
    m.add("LABEL_NOT_TRAVERSABLE", 0u8)?;
    m.add("LABEL_DROPPED", 255u8)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    batch::register(m)?;
    ros::register(m)?;
    Ok(())
}
