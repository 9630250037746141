//! Build script: does nothing unless the `mujoco` feature is on. Then it checks that
//! `scripts/setup_mujoco.sh` has put the pinned MuJoCo library and Gymnasium's models into
//! `.mujoco/` (its `STAMP` must equal `scripts/mujoco/wheels.txt`), and otherwise stops the build
//! with a message naming that command, before anything gets to the linker. It then puts
//! `.mujoco/lib` on the link search path and in the run path of this package's binaries, tests
//! and benches (no `LD_LIBRARY_PATH` needed), and tells the crate where the MJCF models are.
//!
//! mujoco-rs's own build script finds "the library" through `MUJOCO_DYNAMIC_LINK_DIR`, which
//! `.cargo/config.toml` points at `scripts/mujoco/`: a committed linker script named
//! `libmujoco.so` that forwards to `libmujoco.so.3.17.0` on the search path set here. That file
//! always exists, so a missing setup is reported once, here, whatever order the two build
//! scripts run in.

use std::path::Path;

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    let root = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let root = Path::new(&root);
    let pins_path = root.join("scripts/mujoco/wheels.txt");
    let dest = root.join(".mujoco");
    let stamp_path = dest.join("STAMP");
    println!("cargo::rerun-if-changed={}", pins_path.display());
    println!("cargo::rerun-if-changed={}", stamp_path.display());

    let pins = std::fs::read_to_string(&pins_path).unwrap_or_default();
    let version = pins
        .lines()
        .find_map(|l| l.strip_prefix("mujoco "))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or("?")
        .to_owned();
    let lib_dir = dest.join("lib");
    let lib = lib_dir.join(format!("libmujoco.so.{version}"));
    let assets = dest.join("assets");
    println!("cargo::rerun-if-changed={}", lib.display());

    let problem = match std::fs::read_to_string(&stamp_path) {
        Err(_) => Some("is not set up (no .mujoco/STAMP)".to_owned()),
        Ok(stamp) if stamp != pins => Some(
            "was set up for other pins than scripts/mujoco/wheels.txt (.mujoco/STAMP differs)"
                .to_owned(),
        ),
        Ok(_) if !lib.is_file() => Some(format!("is incomplete: {} is missing", lib.display())),
        Ok(_) if !assets.join("walker2d_v5.xml").is_file() => {
            Some("is incomplete: the MJCF models in .mujoco/assets are missing".to_owned())
        }
        Ok(_) => None,
    };
    if let Some(problem) = problem {
        println!(
            "cargo::error=the `mujoco` feature needs MuJoCo {version} and Gymnasium's models in \
             .mujoco/, which {problem}"
        );
        println!(
            "cargo::error=run `scripts/setup_mujoco.sh` (it fetches the pinned wheels from PyPI \
             and unpacks them there), then build again"
        );
        return;
    }
    if std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR").is_none() {
        println!(
            "cargo::error=MUJOCO_DYNAMIC_LINK_DIR is not set: run cargo inside the repository, \
             where .cargo/config.toml sets it"
        );
        return;
    }
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("linux") {
        println!("cargo::error=the `mujoco` feature is set up for Linux x86_64 only");
        return;
    }
    println!("cargo::rustc-link-search=native={}", lib_dir.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
    println!(
        "cargo::rustc-env=CASCADE_MUJOCO_ASSETS={}",
        assets.display()
    );
    println!("cargo::rustc-env=CASCADE_MUJOCO_VERSION={version}");
}
