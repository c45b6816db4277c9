//! `weights-gen`: convert, inspect and synthesise MinkowskiEngine checkpoints.
//!
//! - `weights-gen convert IN.pth OUT.safetensors [--f16] [--arch NAME] [--no-validate]`
//! - `weights-gen inspect FILE [--arch NAME]`
//! - `weights-gen synth --arch MinkUNet34C --out FILE.safetensors [--f16] [--seed N]`
//!
//! Exit status 0 on success, 1 when a checkpoint does not match its architecture (every
//! problem is named) or cannot be read, 2 on usage errors.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use trav_spec::config::MinkUNetConfig;
use trav_weights_gen::metadata::{arch_from_metadata, arch_metadata};
use trav_weights_gen::synthetic::{GAIN, synthetic_checkpoint, synthetic_kernels};
use trav_weights_gen::{DType, Loaded, detect_architecture, load_detailed, safetensors, validate};

#[derive(Parser)]
#[command(
    name = "weights-gen",
    version,
    about = "Convert, inspect and synthesise MinkUNet checkpoints"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Convert a checkpoint (.pth or safetensors) to safetensors, after validating it.
    Convert {
        /// Input checkpoint.
        input: PathBuf,
        /// Output safetensors file.
        output: PathBuf,
        /// Store float16 instead of float32.
        #[arg(long)]
        f16: bool,
        /// Validate against this family member (MinkUNet34C, ...) instead of the detected one.
        #[arg(long)]
        arch: Option<String>,
        /// Convert even when no MinkUNet architecture is found or validation fails.
        #[arg(long)]
        no_validate: bool,
    },
    /// Print the format, dtypes, architecture, parameter count, per-layer shapes and the
    /// validation result of a checkpoint.
    Inspect {
        /// Checkpoint file.
        file: PathBuf,
        /// Validate against this family member instead of the detected one.
        #[arg(long)]
        arch: Option<String>,
    },
    /// Write deterministic synthetic weights of a family member.
    Synth {
        /// Family member (MinkUNet14, ..., MinkUNet34C).
        #[arg(long, default_value = "MinkUNet34C")]
        arch: String,
        /// Output safetensors file.
        #[arg(long)]
        out: PathBuf,
        /// Store float16 instead of float32.
        #[arg(long)]
        f16: bool,
        /// Seed of the BN values and (when non-zero) the kernels; 0 gives the shared spec's
        /// kernels.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Kernels only (the shared spec with --gain), no BN or final bias.
        #[arg(long)]
        kernels_only: bool,
        /// Kernel gain with --kernels-only.
        #[arg(long, default_value_t = GAIN)]
        gain: f64,
        /// Input channels.
        #[arg(long, default_value_t = 2)]
        in_channels: u16,
        /// Output channels.
        #[arg(long, default_value_t = 1)]
        out_channels: u16,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Convert {
            input,
            output,
            f16,
            arch,
            no_validate,
        } => convert(&input, &output, f16, arch.as_deref(), no_validate),
        Cmd::Inspect { file, arch } => inspect(&file, arch.as_deref()),
        Cmd::Synth {
            arch,
            out,
            f16,
            seed,
            kernels_only,
            gain,
            in_channels,
            out_channels,
        } => synth(
            &arch,
            &out,
            f16,
            seed,
            kernels_only.then_some(gain),
            in_channels,
            out_channels,
        ),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("weights-gen: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn family(name: &str) -> Result<MinkUNetConfig> {
    MinkUNetConfig::by_name(name).ok_or_else(|| {
        let names: Vec<&str> = MinkUNetConfig::FAMILY.iter().map(|(n, _)| *n).collect();
        anyhow!(
            "unknown architecture `{name}` (known: {})",
            names.join(", ")
        )
    })
}

/// The architecture to check against: `--arch` (with the checkpoint's channel counts when
/// they can be read), else the safetensors metadata, else detection.
fn architecture(l: &Loaded, arch: Option<&str>) -> Result<Option<(String, MinkUNetConfig)>> {
    let detected = detect_architecture(&l.checkpoint);
    if let Some(name) = arch {
        let mut cfg = family(name)?;
        if let Some((_, d)) = detected {
            cfg.in_channels = d.in_channels;
            cfg.out_channels = d.out_channels;
        }
        return Ok(Some((name.to_owned(), cfg)));
    }
    if let Some(a) = arch_from_metadata(&l.metadata) {
        return Ok(Some(a));
    }
    Ok(detected.map(|(n, c)| (n.to_owned(), c)))
}

fn dtype_list(l: &Loaded) -> String {
    let v: Vec<String> = l
        .distinct_dtypes()
        .iter()
        .map(ToString::to_string)
        .collect();
    if v.is_empty() {
        "none".to_owned()
    } else {
        v.join(", ")
    }
}

fn convert(
    input: &Path,
    output: &Path,
    f16: bool,
    arch: Option<&str>,
    no_validate: bool,
) -> Result<ExitCode> {
    let l = load_detailed(input)?;
    for n in &l.notes {
        eprintln!("note: {n}");
    }
    let found = architecture(&l, arch)?;
    let mut md = match &found {
        Some((name, cfg)) => {
            if let Err(e) = validate(&l.checkpoint, cfg) {
                if !no_validate {
                    eprintln!(
                        "weights-gen: {} is not a valid {name}: {e}",
                        input.display()
                    );
                    return Ok(ExitCode::FAILURE);
                }
                eprintln!("warning (--no-validate): {e}");
            }
            arch_metadata(name, cfg)
        }
        None if no_validate => {
            eprintln!("warning (--no-validate): no MinkUNet architecture found");
            Default::default()
        }
        None => bail!(
            "{}: no MinkUNet architecture found (no conv0p1s1/block<N>.0.conv1/final kernels); \
             pass --arch NAME or --no-validate",
            input.display()
        ),
    };
    if let Some(name) = input.file_name().and_then(|n| n.to_str()) {
        md.insert("trav.source".to_owned(), name.to_owned());
    }
    let dtype = if f16 { DType::F16 } else { DType::F32 };
    safetensors::write(&l.checkpoint, output, dtype, &md)?;
    println!(
        "wrote {} ({} tensors, {dtype}, architecture {})",
        output.display(),
        l.checkpoint.tensors.len(),
        found.as_ref().map_or("unknown", |(n, _)| n.as_str())
    );
    Ok(ExitCode::SUCCESS)
}

fn shape_str(s: &[usize]) -> String {
    format!("{s:?}")
}

fn inspect(file: &Path, arch: Option<&str>) -> Result<ExitCode> {
    let l = load_detailed(file)?;
    let ck = &l.checkpoint;
    let elements: usize = ck.tensors.values().map(|t| t.data.len()).sum();
    // PyTorch counts parameters, not buffers (BN running statistics).
    let params: usize = ck
        .tensors
        .iter()
        .filter(|(k, _)| !k.contains("running_mean") && !k.contains("running_var"))
        .map(|(_, t)| t.data.len())
        .sum();
    println!("file:          {}", file.display());
    println!("format:        {}", l.format);
    println!("dtypes:        {}", dtype_list(&l));
    for n in &l.notes {
        println!("note:          {n}");
    }
    for (k, v) in &l.metadata {
        println!("metadata:      {k} = {v}");
    }
    println!("tensors:       {} ({elements} elements)", ck.tensors.len());
    println!("parameters:    {params} (kernels, biases and BN weights; running stats excluded)");
    let Some((name, cfg)) = architecture(&l, arch)? else {
        println!("architecture:  none found (not a MinkUNet checkpoint)");
        for (k, t) in &ck.tensors {
            let dt = l.dtypes.get(k).map_or("?".to_owned(), ToString::to_string);
            println!("  {k:<44} {:<18} {dt}", shape_str(&t.shape));
        }
        return Ok(ExitCode::FAILURE);
    };
    println!(
        "architecture:  {name} (layers {:?}, planes {:?}, init_dim {}, in {}, out {}; {} convolutions, {} parameters)",
        cfg.layers,
        cfg.planes,
        cfg.init_dim,
        cfg.in_channels,
        cfg.out_channels,
        cfg.conv_count(),
        cfg.parameter_count()
    );
    println!("layers:");
    for layer in cfg.conv_layers() {
        let key = format!("{}.kernel", layer.id);
        let found = ck
            .get(&key)
            .map_or("MISSING".to_owned(), |t| shape_str(&t.shape));
        let dt = l
            .dtypes
            .get(&key)
            .map_or(String::new(), ToString::to_string);
        let mut bn = String::new();
        let _ = layer.id.fmt_bn(&mut bn);
        let bn = if layer.has_bn {
            let k = format!("{bn}.bn.weight");
            format!(
                "{bn} {}",
                ck.get(&k)
                    .map_or("MISSING".to_owned(), |t| shape_str(&t.shape))
            )
        } else {
            "bias ".to_owned()
                + &ck
                    .get("final.bias")
                    .map_or("MISSING".to_owned(), |t| shape_str(&t.shape))
        };
        println!(
            "  {:<28} {:>4} -> {:<4} kernel {:<16} {:<8} {bn}",
            layer.id.to_string(),
            layer.c_in,
            layer.c_out,
            found,
            dt
        );
    }
    match validate(ck, &cfg) {
        Ok(()) => {
            println!("validation:    ok");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            println!("validation:    FAILED\n{e}");
            Ok(ExitCode::FAILURE)
        }
    }
}

fn synth(
    arch: &str,
    out: &Path,
    f16: bool,
    seed: u64,
    kernels_only_gain: Option<f64>,
    in_channels: u16,
    out_channels: u16,
) -> Result<ExitCode> {
    let mut cfg = family(arch)?;
    cfg.in_channels = in_channels;
    cfg.out_channels = out_channels;
    let ck = match kernels_only_gain {
        Some(g) => synthetic_kernels(&cfg, g),
        None => synthetic_checkpoint(&cfg, seed),
    };
    let mut md = arch_metadata(arch, &cfg);
    md.insert(
        "trav.synthetic".to_owned(),
        match kernels_only_gain {
            Some(g) => format!("kernels only, gain {g}"),
            None => format!("seed {seed}"),
        },
    );
    let dtype = if f16 { DType::F16 } else { DType::F32 };
    safetensors::write(&ck, out, dtype, &md).with_context(|| format!("synthesising {arch}"))?;
    println!(
        "wrote {} ({arch}, {} tensors, {dtype})",
        out.display(),
        ck.tensors.len()
    );
    Ok(ExitCode::SUCCESS)
}
