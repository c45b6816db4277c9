//! What the ROS 2 node (`ros/`, `trav-ros`) needs from Rust: a cloud processor that takes a
//! `sensor_msgs/msg/PointCloud2` as the CDR bytes the middleware carries and gives every
//! output as CDR bytes (`trav_host::pipeline::cloud`, the code `trav infer BAG` runs), and a
//! bag reader that yields recorded CDR messages up to a cut (`trav_host::io::bag::read`).
//!
//! Must not: hold any ROS state (the node does).

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::path::PathBuf;
use std::sync::Mutex;
use trav_host::pipeline::cloud::{self, CloudSettings, Transform};
use trav_host::pipeline::{Network, resolve_model};
use trav_host::threads::Threads;

fn err(e: anyhow::Error) -> PyErr {
    PyRuntimeError::new_err(format!("{e:#}"))
}

/// Runs the network on PointCloud2 messages as CDR bytes: `process(cdr)` gives a dict of
/// the outputs as CDR bytes (`labeled`, `traversable`, `non_traversable`, `grid`) and the
/// run's counts and timings. The same code as `trav infer BAG`; releases the GIL.
#[pyclass(frozen, module = "trav")]
struct CloudProcessor {
    net: Network,
    exec: Threads,
    settings: CloudSettings,
    path: PathBuf,
}

#[pymethods]
impl CloudProcessor {
    #[new]
    #[pyo3(signature = (model = None, engine = "int8", threshold = None, voxel = None,
        isa = "auto", threads = None, grid_resolution = 0.2, grid_cells = 460,
        grid_max_z = f32::INFINITY, max_points = 2_000_000, base_frame = None,
        sensor_to_base = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        model: Option<PathBuf>,
        engine: &str,
        threshold: Option<f32>,
        voxel: Option<f64>,
        isa: &str,
        threads: Option<usize>,
        grid_resolution: f32,
        grid_cells: u32,
        grid_max_z: f32,
        max_points: usize,
        base_frame: Option<String>,
        sensor_to_base: Option<[f64; 6]>,
    ) -> PyResult<Self> {
        let run = resolve_model(model.as_deref(), voxel, threshold).map_err(err)?;
        let kern = trav_host::pipeline::kernels(isa).map_err(err)?;
        let engine = engine.to_owned();
        let net = py
            .detach(|| Network::for_run(&engine, &run, None))
            .map_err(err)?
            .with_kernels(kern);
        let grid = trav_core::grid::GridConfig {
            max_z: grid_max_z,
            ..trav_core::grid::GridConfig::centred(grid_resolution, grid_cells)
        };
        grid.validate()
            .map_err(|e| PyValueError::new_err(format!("grid: {e}")))?;
        let base = match base_frame.filter(|f| !f.is_empty()) {
            Some(f) => {
                let t = sensor_to_base.unwrap_or([0.0; 6]);
                let tf = Transform::from_xyz_rpy([t[0], t[1], t[2]], [t[3], t[4], t[5]])
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                Some((f, tf))
            }
            None => None,
        };
        Ok(Self {
            net,
            exec: threads.map_or_else(Threads::all_cores, Threads::new),
            settings: CloudSettings {
                pre: trav_core::preprocess::PreprocessConfig::default(),
                voxel: run.voxel,
                grid,
                max_points,
                base,
            },
            path: run.model,
        })
    }

    /// One cloud (CDR bytes of a `sensor_msgs/msg/PointCloud2`); `threshold` replaces the
    /// model's own for this cloud. Raises `RuntimeError` with the reason for a malformed
    /// cloud.
    #[pyo3(signature = (cdr, threshold = None))]
    fn process<'py>(
        &self,
        py: Python<'py>,
        cdr: &[u8],
        threshold: Option<f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        // `bytes` are immutable and the caller holds them for the call: read in place.
        let o = py
            .detach(|| cloud::process(&self.net, &self.exec, cdr, &self.settings, threshold))
            .map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("labeled", PyBytes::new(py, &o.labeled))?;
        d.set_item("traversable", PyBytes::new(py, &o.traversable))?;
        d.set_item("non_traversable", PyBytes::new(py, &o.non_traversable))?;
        d.set_item("grid", PyBytes::new(py, &o.grid))?;
        d.set_item("sec", o.header.sec)?;
        d.set_item("nanosec", o.header.nanosec)?;
        d.set_item("frame_id", o.header.frame_id)?;
        d.set_item("points", o.points)?;
        d.set_item("kept", o.kept)?;
        d.set_item("traversable_points", o.traversable_points)?;
        d.set_item("dropped_non_finite", o.dropped.non_finite)?;
        d.set_item("dropped_no_return", o.dropped.no_return)?;
        d.set_item("dropped_outside_crop", o.dropped.outside_crop)?;
        d.set_item("voxels", o.voxels)?;
        d.set_item("known_cells", o.known_cells)?;
        d.set_item("isa", o.isa)?;
        d.set_item("decode_ms", o.decode_s * 1e3)?;
        d.set_item("infer_ms", o.infer_s * 1e3)?;
        d.set_item("encode_ms", o.encode_s * 1e3)?;
        Ok(d)
    }

    /// `"int8"` or `"float"`.
    #[getter]
    fn engine(&self) -> &'static str {
        self.net.engine()
    }

    /// The model's own threshold (what `process` applies without one).
    #[getter]
    fn threshold(&self) -> f32 {
        self.net.threshold()
    }

    /// Voxel size, metres.
    #[getter]
    fn voxel(&self) -> f64 {
        self.settings.voxel
    }

    /// The int8 kernels' instruction set (`None`: the float engine).
    #[getter]
    fn isa(&self) -> Option<&'static str> {
        self.net.isa().map(|i| i.name())
    }

    /// The checkpoint's path (for the compiled-in model, the one it was built from).
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// The model's name as the node reports it.
    #[getter]
    fn model_name(&self) -> String {
        self.path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default()
    }
}

/// The recorded messages of one topic of a ROS 2 bag (`.mcap`), in bag order, as
/// `(log_time_ns, publish_time_ns, cdr_bytes)`; a bag cut off mid-recording ends at its
/// last complete message and then `cut` says where and why (None for a whole bag).
#[pyclass(module = "trav")]
struct BagReader {
    inner: Mutex<trav_host::io::bag::Messages>,
    topic: String,
    cut: Option<String>,
}

#[pymethods]
impl BagReader {
    #[new]
    fn new(path: PathBuf, topic: String) -> PyResult<Self> {
        let inner = trav_host::io::bag::read(&path).map_err(err)?;
        Ok(Self {
            inner: Mutex::new(inner),
            topic,
            cut: None,
        })
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(
        mut slf: PyRefMut<'py, Self>,
        py: Python<'py>,
    ) -> PyResult<Option<(u64, u64, Bound<'py, PyBytes>)>> {
        let topic = slf.topic.clone();
        let mut cut = None;
        let next = {
            let mut it = slf
                .inner
                .lock()
                .map_err(|_| PyRuntimeError::new_err("bag reader poisoned"))?;
            let m = it.by_ref().find(|m| m.channel.topic == topic);
            if m.is_none() {
                cut = it.cut().map(ToString::to_string);
            }
            m
        };
        match next {
            Some(m) => Ok(Some((
                m.log_time,
                m.publish_time,
                PyBytes::new(py, &m.data),
            ))),
            None => {
                slf.cut = cut;
                Ok(None)
            }
        }
    }

    /// Why the bag ended before its footer (after iteration), or None.
    #[getter]
    fn cut(&self) -> Option<String> {
        self.cut.clone()
    }
}

/// Adds the node's classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CloudProcessor>()?;
    m.add_class::<BagReader>()?;
    Ok(())
}
