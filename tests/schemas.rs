//! The generated schemas (`runtime schemas`): the checked-in files are what
//! the table gives today; the C header compiles with its asserts as C11 and
//! as C++; the Python module loads (its own asserts hold its ctypes to the
//! Rust layout); and both compute the checksum Rust does, so that an
//! outside publisher's samples are accepted.

mod common;

use hoverguard_schemas::{
    checksum, AltimeterSample, DepthImage, PlantTruth, Sample, SCHEMA_VERSION,
};
use std::path::{Path, PathBuf};
use std::process::Command;

fn runtime() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn generated() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shm_schemas/generated")
}

fn fresh(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-schemas-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    common::ran(
        Command::new(runtime()).args(["schemas", "--out"]).arg(&d),
        "runtime schemas",
    );
    d
}

#[test]
fn the_checked_in_files_are_what_the_table_generates() {
    let d = fresh("diff");
    for f in ["hoverguard_schemas.h", "hoverguard_schemas.py"] {
        let (a, b) = (d.join(f), generated().join(f));
        let (a, b) = (
            std::fs::read_to_string(a).unwrap(),
            std::fs::read_to_string(&b).unwrap(),
        );
        assert!(
            a == b,
            "shm_schemas/generated/{f} is stale: `cargo run --release --bin runtime -- schemas --out shm_schemas/generated`"
        );
    }
}

#[test]
fn an_out_folder_it_cannot_make_is_exit_2_naming_the_flag() {
    let o = Command::new(runtime())
        .args(["schemas", "--out", "/proc/hoverguard-schemas"])
        .output()
        .unwrap();
    common::assert_usage(&o, &["--out /proc/hoverguard-schemas", "cannot create it"]);
}

/// The samples both other languages seal: a control sample whose size is
/// no multiple of 32 bytes, and a bulk one whose checksum covers its start.
fn vectors() -> (PlantTruth, AltimeterSample, Box<DepthImage>) {
    let mut t = PlantTruth {
        z: 0.5,
        v: -0.25,
        thrust: 4.2,
        x_f: 0.1,
        command: 1,
        ..Default::default()
    };
    t.header.tick = 7;
    t.header.publish_ns = 123_456_789;
    t.header.seq = 3;
    t.header.schema_version = SCHEMA_VERSION;
    t.header.incarnation = 1;
    let mut a = AltimeterSample {
        y_range: 0.41,
        shared: [0.4, -0.01, 0.02],
        shared_tick: 20,
        delta: 0.0,
        range_valid: 1,
        flags: 2,
        ..Default::default()
    };
    a.header = t.header;
    // 1.2 MiB: on the heap, zeroed as its Default is
    // SAFETY: a DepthImage is plain data; every bit pattern, zeros too, is one
    let mut d: Box<DepthImage> = unsafe { Box::new_zeroed().assume_init() };
    (d.capture_tick, d.frame, d.height_m) = (9, 2, 0.75);
    (d.width, d.height, d.valid) = (640, 480, 1);
    d.header = t.header;
    d.depth[0] = 1.5;
    (t, a, d)
}

fn sealed<T: Sample>(v: &mut T) -> u64 {
    v.header_mut().checksum = 0;
    checksum(v)
}

/// What both programs print: the three checksums Rust computes, and the
/// service name of `truth` in run `r1`.
fn sealed_line() -> String {
    let (mut t, mut a, mut depth) = vectors();
    format!(
        "{} {} {} hoverguard/r1/truth\n",
        sealed(&mut t),
        sealed(&mut a),
        sealed(depth.as_mut())
    )
}

#[test]
fn the_c_header_compiles_with_its_asserts_and_seals_as_rust_does() {
    let d = fresh("c");
    let src = d.join("seal.c");
    std::fs::write(
        &src,
        r#"#include "hoverguard_schemas.h"
#include <inttypes.h>
static hg_depth_image_t depth;
int main(void) {
    hg_plant_truth_t t = {0};
    hg_altimeter_sample_t a = {0};
    hg_header_t h = {7, 123456789, 3, HG_SCHEMA_VERSION, 1, 0};
    t.header = h; t.z = 0.5; t.v = -0.25; t.thrust = 4.2; t.x_f = 0.1; t.command = 1;
    a.header = h; a.y_range = 0.41; a.shared[0] = 0.4; a.shared[1] = -0.01; a.shared[2] = 0.02;
    a.shared_tick = 20; a.range_valid = 1; a.flags = 2;
    depth.header = h; depth.capture_tick = 9; depth.frame = 2; depth.height_m = 0.75;
    depth.width = 640; depth.height = 480; depth.valid = 1; depth.depth[0] = 1.5f;
    hg_seal(&t, HG_PLANT_TRUTH_CHECKED_BYTES);
    hg_seal(&a, HG_ALTIMETER_SAMPLE_CHECKED_BYTES);
    hg_seal(&depth, HG_DEPTH_IMAGE_CHECKED_BYTES);
    char name[128];
    hg_service_name(name, sizeof name, "r1", HG_STREAM_TRUTH);
    printf("%" PRIu64 " %" PRIu64 " %" PRIu64 " %s\n", t.header.checksum, a.header.checksum,
           depth.header.checksum, name);
    return 0;
}
"#,
    )
    .unwrap();
    let exe = d.join("seal");
    common::ran(
        Command::new("cc")
            .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
            .arg(&d)
            .arg(&src)
            .arg("-o")
            .arg(&exe),
        "cc seal.c",
    );
    // and as C++, its asserts as static_assert
    let cpp = d.join("use.cpp");
    std::fs::write(&cpp, "#include \"hoverguard_schemas.h\"\nint main() { return sizeof(hg_vision_pose_t) == 72 ? 0 : 1; }\n").unwrap();
    common::ran(
        Command::new("c++")
            .args(["-std=c++17", "-Wall", "-Werror", "-fsyntax-only", "-I"])
            .arg(&d)
            .arg(&cpp),
        "c++ use.cpp",
    );
    let out = common::ran(&mut Command::new(&exe), "seal");
    assert_eq!(String::from_utf8_lossy(&out.stdout), sealed_line());
}

#[test]
fn the_python_module_loads_and_seals_as_rust_does() {
    let d = fresh("py");
    let script = r#"
import sys
sys.path.insert(0, sys.argv[1])
import hoverguard_schemas as hg
h = hg.Header(7, 123456789, 3, hg.SCHEMA_VERSION, 1, 0)
t = hg.PlantTruth(header=h, z=0.5, v=-0.25, thrust=4.2, x_f=0.1, command=1)
a = hg.AltimeterSample(header=h, y_range=0.41, shared_tick=20, range_valid=1, flags=2)
a.shared[0], a.shared[1], a.shared[2] = 0.4, -0.01, 0.02
d = hg.DepthImage(header=h, capture_tick=9, frame=2, height_m=0.75, width=640, height=480, valid=1)
d.depth[0] = 1.5
for s in (t, a, d):
    hg.seal(s)
assert hg.STREAMS["truth"][0] is hg.PlantTruth and hg.PlantTruth.type_name() == "hoverguard::PlantTruth"
print(t.header.checksum, a.header.checksum, d.header.checksum, hg.service_name("r1", "truth"))
"#;
    let out = common::ran(
        Command::new("python3").arg("-c").arg(script).arg(&d),
        "python3 hoverguard_schemas",
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout), sealed_line());
}
