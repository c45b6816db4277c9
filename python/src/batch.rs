//! `trav._batch`: what the `trav-batch` driver (`trav.batch`, the Python source beside this
//! file, `batch.py`) and its Ray workers call, wrapping `trav_host::batch` so that every
//! output equals the single-machine command's, bit for bit. Also registers `trav.batch`
//! (that source, run as a module of the package) and the console script's entry point.
//!
//! Must not: schedule, retry or talk to Ray (that is `batch.py`'s).

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyModule};
use std::path::PathBuf;
use trav_host::batch as hb;

/// The driver and worker code, run as the module `trav.batch`.
const DRIVER: &str = include_str!("batch.py");

fn err(e: anyhow::Error) -> PyErr {
    PyRuntimeError::new_err(format!("{e:#}"))
}

/// The network of a `trav infer` command line (its options, without the scan, `--out` and
/// `--grid`), loaded once for many scans.
#[pyclass(frozen, module = "trav._batch")]
struct InferJob(hb::InferJob);

#[pymethods]
impl InferJob {
    #[new]
    fn new(py: Python<'_>, argv: Vec<String>) -> PyResult<Self> {
        py.detach(|| hb::InferJob::from_argv(&argv))
            .map(Self)
            .map_err(err)
    }

    /// The int8 convolutions' instruction set (`float` for the float engine).
    #[getter]
    fn isa(&self) -> &'static str {
        self.0.isa_name()
    }

    /// `int8` or `float`.
    #[getter]
    fn engine(&self) -> &'static str {
        self.0.engine()
    }

    /// Runs a scan and writes what `trav infer SCAN --out OUT [--grid GRID]` writes; returns
    /// the files written.
    #[pyo3(signature = (scan, out, grid = None))]
    fn scan(
        &self,
        py: Python<'_>,
        scan: PathBuf,
        out: PathBuf,
        grid: Option<PathBuf>,
    ) -> PyResult<Vec<PathBuf>> {
        py.detach(|| self.0.scan(&scan, &out, grid.as_deref()))
            .map(|d| d.files)
            .map_err(err)
    }

    /// Runs clouds of `topic` read by a [`BagStream`] (`(index, log_time, publish_time,
    /// cdr)` each), writing `dir/NNNNNN.npy`; a dict per cloud: `index`, `error` (None or
    /// the message), and for a cloud that ran `npy`, `log_time`, `publish_time`, `cloud`
    /// and `grid` (CDR bytes), `csv` (its latency row).
    fn clouds<'py>(
        &self,
        py: Python<'py>,
        topic: String,
        clouds: Vec<(usize, u64, u64, Vec<u8>)>,
        dir: PathBuf,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let raw: Vec<hb::RawCloud> = clouds
            .into_iter()
            .map(|(index, log_time, publish_time, data)| hb::RawCloud {
                index,
                log_time,
                publish_time,
                data,
            })
            .collect();
        let r = py
            .detach(|| self.0.clouds(&topic, &raw, &dir))
            .map_err(err)?;
        let mut out = Vec::new();
        for (c, rc) in r.into_iter().zip(&raw) {
            let d = PyDict::new(py);
            d.set_item("index", rc.index)?;
            match c {
                Ok(c) => {
                    d.set_item("error", py.None())?;
                    d.set_item("npy", c.npy)?;
                    d.set_item("log_time", c.log_time)?;
                    d.set_item("publish_time", c.publish_time)?;
                    d.set_item("cloud", PyBytes::new(py, &c.cloud_cdr))?;
                    d.set_item("grid", PyBytes::new(py, &c.grid_cdr))?;
                    d.set_item("csv", c.csv_row)?;
                }
                Err(e) => d.set_item("error", format!("{e:#}"))?,
            }
            out.push(d);
        }
        Ok(out)
    }
}

/// `(index, log_time, publish_time, cdr bytes)` of a cloud read from a bag.
type PyCloud<'py> = (usize, u64, u64, Bound<'py, PyBytes>);

/// The clouds of a bag topic in bag order, read once where the job started.
#[pyclass(frozen, module = "trav._batch")]
struct BagStream(std::sync::Mutex<hb::BagStream>);

#[pymethods]
impl BagStream {
    #[new]
    fn new(py: Python<'_>, bag: PathBuf, topic: String) -> PyResult<Self> {
        py.detach(|| hb::BagStream::open(&bag, &topic))
            .map(|s| Self(std::sync::Mutex::new(s)))
            .map_err(err)
    }

    /// The next at most `n` clouds as `(index, log_time, publish_time, cdr bytes)`.
    fn next_batch<'py>(&self, py: Python<'py>, n: usize) -> PyResult<Vec<PyCloud<'py>>> {
        let batch = py
            .detach(|| match self.0.lock() {
                Ok(mut s) => s.next_batch(n),
                Err(_) => Err(anyhow::anyhow!("a previous read of this bag panicked")),
            })
            .map_err(err)?;
        Ok(batch
            .into_iter()
            .map(|c| {
                (
                    c.index,
                    c.log_time,
                    c.publish_time,
                    PyBytes::new(py, &c.data),
                )
            })
            .collect())
    }
}

/// Number of clouds on a bag topic (an error for a topic the bag lacks or that is not
/// `sensor_msgs/msg/PointCloud2` in CDR).
#[pyfunction]
fn bag_clouds(py: Python<'_>, bag: PathBuf, topic: String) -> PyResult<u64> {
    py.detach(|| hb::bag_clouds(&bag, &topic)).map_err(err)
}

/// `dir/labels.mcap` and `dir/latency.csv` of a bag topic, written a cloud at a time in bag
/// order as `trav infer BAG --topic TOPIC` writes them.
#[pyclass(frozen, module = "trav._batch")]
struct BagOutputs(std::sync::Mutex<Option<hb::BagOutputs>>);

impl BagOutputs {
    fn with<R>(
        &self,
        f: impl FnOnce(&mut Option<hb::BagOutputs>) -> anyhow::Result<R>,
    ) -> PyResult<R> {
        let mut g = self
            .0
            .lock()
            .map_err(|_| PyRuntimeError::new_err("a previous write panicked"))?;
        f(&mut g).map_err(err)
    }
}

#[pymethods]
impl BagOutputs {
    #[new]
    fn new(py: Python<'_>, dir: PathBuf, topic: String) -> PyResult<Self> {
        py.detach(|| hb::BagOutputs::create(&dir, &topic))
            .map(|o| Self(std::sync::Mutex::new(Some(o))))
            .map_err(err)
    }

    /// The next cloud: `(log_time, publish_time, cloud, grid, csv_row)` as a worker gave it.
    fn write(
        &self,
        py: Python<'_>,
        log_time: u64,
        publish_time: u64,
        cloud: Vec<u8>,
        grid: Vec<u8>,
        csv_row: String,
    ) -> PyResult<()> {
        py.detach(|| {
            self.with(|o| match o {
                Some(o) => o.write(log_time, publish_time, &cloud, &grid, &csv_row),
                None => Err(anyhow::anyhow!("the bag's outputs are finished")),
            })
        })
    }

    /// Closes `labels.mcap` and writes `latency.csv`.
    fn finish(&self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| {
            self.with(|o| match o.take() {
                Some(o) => o.finish(),
                None => Err(anyhow::anyhow!("the bag's outputs are finished")),
            })
        })
    }
}

/// The files of a model (weights, card, calibration; those that exist).
#[pyfunction]
fn model_files(model: PathBuf) -> PyResult<Vec<PathBuf>> {
    hb::model_files(&model).map_err(err)
}

/// The shipped default model's weights path (`$TRAV_MODEL_DIR` or the repository's).
#[pyfunction]
fn default_model() -> PathBuf {
    trav_host::model_card::default_model()
}

/// The networks of a `trav eval` command line (its options as typed), on a worker.
#[pyclass(frozen, module = "trav._batch")]
struct EvalNetworks(hb::EvalNetworks);

#[pymethods]
impl EvalNetworks {
    #[new]
    fn new(py: Python<'_>, argv: Vec<String>) -> PyResult<Self> {
        py.detach(|| hb::EvalNetworks::from_argv(&argv))
            .map(Self)
            .map_err(err)
    }

    /// `[(spool name, float32 .npy bytes)]`: scan `index`'s probabilities from every network
    /// at each angle.
    fn probabilities<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        scan: PathBuf,
        angles: Vec<f64>,
    ) -> PyResult<Vec<(String, Bound<'py, PyBytes>)>> {
        let r = py
            .detach(|| self.0.probabilities(index, &scan, &angles))
            .map_err(err)?;
        Ok(r.into_iter()
            .map(|p| (p.name, PyBytes::new(py, &p.npy)))
            .collect())
    }
}

/// A `trav eval` command line where the job started: its scans, what the workers compute,
/// and the evaluation.
#[pyclass(frozen, module = "trav._batch")]
struct EvalJob(hb::EvalJob);

#[pymethods]
impl EvalJob {
    #[new]
    fn new(py: Python<'_>, argv: Vec<String>) -> PyResult<Self> {
        py.detach(|| hb::EvalJob::from_argv(&argv))
            .map(Self)
            .map_err(err)
    }

    /// The scans, in evaluation order.
    fn scans(&self) -> Vec<PathBuf> {
        self.0.scans()
    }

    /// The output folder.
    #[getter]
    fn out(&self) -> PathBuf {
        self.0.out().to_path_buf()
    }

    /// `[(index, angles, spool names)]` the evaluation of the scans not excluded reads.
    fn needs(&self, excluded: Vec<usize>) -> Vec<(usize, Vec<f64>, Vec<String>)> {
        self.0.needs(&excluded)
    }

    /// Evaluates from the spool and writes `trav eval`'s outputs: a dict with `scans`,
    /// `files` and `f1` (`[(engine, per-scan mean, pooled)]`).
    fn finish<'py>(
        &self,
        py: Python<'py>,
        spool: PathBuf,
        excluded: Vec<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let r = py
            .detach(|| self.0.finish(&spool, &excluded))
            .map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("scans", r.scans)?;
        d.set_item("files", r.files)?;
        d.set_item("f1", r.f1)?;
        Ok(d)
    }
}

/// `trav-batch`'s entry point: `trav.batch.main()`.
#[pyfunction]
fn _batch_main(py: Python<'_>) -> PyResult<i32> {
    let m = py.import("trav.batch")?;
    m.getattr("main")?.call0()?.extract()
}

/// Adds `trav._batch` and `trav.batch` to the package module `m`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let b = PyModule::new(py, "trav._batch")?;
    b.add_class::<InferJob>()?;
    b.add_class::<BagStream>()?;
    b.add_class::<EvalNetworks>()?;
    b.add_class::<EvalJob>()?;
    b.add_function(wrap_pyfunction!(bag_clouds, &b)?)?;
    b.add_class::<BagOutputs>()?;
    b.add_function(wrap_pyfunction!(model_files, &b)?)?;
    b.add_function(wrap_pyfunction!(default_model, &b)?)?;
    m.add_submodule(&b)?;
    let modules = py.import("sys")?.getattr("modules")?;
    modules.set_item("trav._batch", &b)?;
    m.add_function(wrap_pyfunction!(_batch_main, m)?)?;
    // `trav` is not in sys.modules yet while it initialises: the driver imports it (and
    // `trav._batch`, Ray) inside its functions, never at the top.
    let code =
        std::ffi::CString::new(DRIVER).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let d = PyModule::from_code(py, &code, c"trav/batch.py", c"trav.batch")?;
    m.add_submodule(&d)?;
    modules.set_item("trav.batch", &d)?;
    Ok(())
}
