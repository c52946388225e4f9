//! The Piper URDF and the description parser: the file's contents, and typed errors (never panics) for bad
//! files.

use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector3};
use torl_hw::description::{
    DescriptionError, Geometry, JointKind, RobotDescription, piper_urdf_path,
};
use torl_hw::kinematics::{ArmKinematics, KinematicsError};

type TestResult = Result<(), Box<dyn std::error::Error>>;

const FILE: &str = "test.urdf";

fn piper() -> Result<RobotDescription, DescriptionError> {
    RobotDescription::from_urdf_file(&piper_urdf_path())
}

fn piper_xml() -> Result<String, std::io::Error> {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/piper.urdf"))
}

/// The Piper URDF with every `from` replaced by `to` (`from` must occur).
fn edited(from: &str, to: &str) -> Result<String, Box<dyn std::error::Error>> {
    let xml = piper_xml()?;
    if !xml.contains(from) {
        return Err(format!("`{from}` not in piper.urdf").into());
    }
    Ok(xml.replace(from, to))
}

#[test]
#[allow(
    clippy::approx_constant,
    reason = "joint2's upper limit is the vendor's literal 3.14, not π"
)]
fn piper_urdf_has_the_facts_joint_table() -> TestResult {
    let d = piper()?;
    assert_eq!(d.name, "piper");
    let expected = [
        ("joint1", "base_link", "link1", -2.618, 2.618, 100.0, 5.0),
        ("joint2", "link1", "link2", 0.0, 3.14, 100.0, 5.0),
        ("joint3", "link2", "link3", -2.967, 0.0, 100.0, 5.0),
        ("joint4", "link3", "link4", -1.745, 1.745, 100.0, 5.0),
        ("joint5", "link4", "link5", -1.22, 1.22, 100.0, 5.0),
        ("joint6", "link5", "link6", -2.0944, 2.0944, 100.0, 3.0),
        ("joint7", "gripper_base", "link7", 0.0, 0.035, 10.0, 1.0),
        ("joint8", "gripper_base", "link8", -0.035, 0.0, 10.0, 1.0),
    ];
    for (name, parent, child, lower, upper, effort, velocity) in expected {
        let j = d.joint(name)?;
        assert_eq!(
            (j.parent.as_str(), j.child.as_str()),
            (parent, child),
            "{name}"
        );
        assert_eq!(
            [j.lower, j.upper, j.effort, j.velocity],
            [lower, upper, effort, velocity],
            "{name}"
        );
    }
    assert_eq!(d.joint("joint3")?.kind, JointKind::Revolute);
    assert_eq!(d.joint("joint7")?.kind, JointKind::Prismatic);
    assert_eq!(d.joint("joint8")?.axis.into_inner(), -Vector3::z());
    assert_eq!(d.joint("joint6_to_gripper_base")?.kind, JointKind::Fixed);
    let tcp = d.joint("joint_tcp")?;
    assert_eq!(
        (tcp.kind, tcp.parent.as_str(), tcp.child.as_str()),
        (JointKind::Fixed, "gripper_base", "tcp")
    );
    assert!((tcp.origin.translation.vector - Vector3::new(0.0, 0.0, 0.1708)).norm() < 1e-12);
    Ok(())
}

#[test]
fn chain_lists_joints_from_base_to_tip() -> TestResult {
    let d = piper()?;
    let names: Vec<&str> = d
        .chain("base_link", "tcp")?
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    let expected = [
        "joint1",
        "joint2",
        "joint3",
        "joint4",
        "joint5",
        "joint6",
        "joint6_to_gripper_base",
        "joint_tcp",
    ];
    assert_eq!(names, expected);
    assert!(d.chain("link3", "link3")?.is_empty());
    match d.chain("link7", "tcp") {
        Err(DescriptionError::NoChain { at, .. }) => assert_eq!(at, "base_link"),
        other => panic!("expected NoChain, got {other:?}"),
    }
    Ok(())
}

#[test]
fn arm_masses_and_shapes_are_plausible() -> TestResult {
    let d = piper()?;
    let moving: f64 = d
        .links
        .iter()
        .filter(|l| l.name != "base_link")
        .map(|l| l.mass_kg)
        .sum();
    assert!((3.0..5.0).contains(&moving), "arm mass {moving} kg");
    for link in d.links.iter().filter(|l| l.name != "tcp") {
        assert_eq!(link.collisions.len(), 1, "{}", link.name);
        assert!(link.mass_kg > 0.0, "{}", link.name);
    }
    let gripper = d.link("gripper_base")?;
    match gripper.collisions[0].geometry {
        Geometry::Box { size_m } => assert!(size_m[0] <= 0.09 && size_m[1] <= 0.09, "{size_m:?}"),
        ref other => panic!("gripper_base should be a box, is {other:?}"),
    }
    Ok(())
}

/// Inertia tensor of a solid shape about its centre, in its own frame, kg·m².
fn shape_inertia(mass: f64, geometry: &Geometry) -> Matrix3<f64> {
    let diag = match *geometry {
        Geometry::Box { size_m: [x, y, z] } => {
            Vector3::new(y * y + z * z, x * x + z * z, x * x + y * y) * (mass / 12.0)
        }
        Geometry::Cylinder {
            radius_m: r,
            length_m: h,
        } => {
            let side = mass * (3.0 * r * r + h * h) / 12.0;
            Vector3::new(side, side, mass * r * r / 2.0)
        }
        Geometry::Sphere { radius_m: r } => Vector3::repeat(0.4 * mass * r * r),
    };
    Matrix3::from_diagonal(&diag)
}

#[test]
fn inertials_are_those_of_the_collision_shapes() -> TestResult {
    let d = piper()?;
    for link in d.links.iter().filter(|l| !l.collisions.is_empty()) {
        let shape = &link.collisions[0];
        let com = Vector3::from(link.com_m);
        assert!(
            (com - shape.origin.translation.vector).norm() < 1e-6,
            "{} com {com}",
            link.name
        );
        let to_link = |r: &UnitQuaternion<f64>, inertia: Matrix3<f64>| {
            let r = r.to_rotation_matrix();
            r.matrix() * inertia * r.matrix().transpose()
        };
        let expected = to_link(
            &shape.origin.rotation,
            shape_inertia(link.mass_kg, &shape.geometry),
        );
        let diag = Matrix3::from_diagonal(&Vector3::from(link.inertia_diag_kgm2));
        let got = to_link(&link.inertia_frame, diag);
        let error = (got - expected).norm() / expected.norm();
        assert!(
            error < 1e-4,
            "{}: inertia {got} vs shape {expected}",
            link.name
        );
    }
    Ok(())
}

/// Centre of a finger's inner (pad contact) face in its own frame: local z = 0, mid-length.
const FINGER_FACE: Point3<f64> = Point3::new(0.0, 0.025, 0.0);

#[test]
fn fingers_open_symmetrically_along_gripper_y() -> TestResult {
    let d = piper()?;
    let (j7, j8) = (d.joint("joint7")?, d.joint("joint8")?);
    let left = j7.transform(0.02) * FINGER_FACE;
    let right = j8.transform(-0.02) * FINGER_FACE;
    assert!(
        (left - Point3::new(0.0, -0.02, 0.1608)).norm() < 1e-6,
        "link7 face at {left}"
    );
    assert!(
        (right - Point3::new(0.0, 0.02, 0.1608)).norm() < 1e-6,
        "link8 face at {right}"
    );
    let closed = (j7.transform(0.0) * FINGER_FACE - j8.transform(0.0) * FINGER_FACE).norm();
    assert!(closed < 1e-6, "closed fingers are {closed} m apart");
    // Each finger's outward direction (local +z) points away from the other finger.
    let outward7 = j7.transform(0.02).rotation * Vector3::z();
    let outward8 = j8.transform(-0.02).rotation * Vector3::z();
    assert!(
        outward7.y < -0.999 && outward8.y > 0.999,
        "{outward7} {outward8}"
    );
    Ok(())
}

#[test]
fn finger_boxes_leave_the_pad_layer_free() -> TestResult {
    let d = piper()?;
    for name in ["link7", "link8"] {
        let shape = &d.link(name)?.collisions[0];
        let Geometry::Box { size_m } = shape.geometry else {
            panic!("{name} should be a box");
        };
        let centre = shape.origin.translation.vector;
        let inner_z = centre.z - size_m[2] / 2.0;
        let along = (centre.y - size_m[1] / 2.0, centre.y + size_m[1] / 2.0);
        assert!(
            (inner_z - 0.004).abs() < 1e-9,
            "{name} inner face at {inner_z}"
        );
        assert!(
            (along.0 + 0.005).abs() < 1e-9 && (along.1 - 0.055).abs() < 1e-9,
            "{name} spans {along:?}"
        );
        assert!(
            (size_m[0] - 0.0185).abs() < 1e-9,
            "{name} width {}",
            size_m[0]
        );
    }
    Ok(())
}

#[test]
fn missing_file_is_an_io_error_naming_the_path() {
    let path = std::path::Path::new("/nonexistent/dir/robot.urdf");
    match RobotDescription::from_urdf_file(path) {
        Err(e @ DescriptionError::Io { .. }) => {
            assert!(e.to_string().contains("/nonexistent/dir/robot.urdf"), "{e}")
        }
        other => panic!("expected Io, got {other:?}"),
    }
}

#[test]
fn malformed_xml_is_a_parse_error_naming_the_file() {
    for xml in ["<robot name=\"x\"><link name=\"a\">", "not xml at all", ""] {
        match RobotDescription::from_urdf_str(xml, FILE) {
            Err(e @ DescriptionError::Parse { .. }) => assert!(e.to_string().contains(FILE), "{e}"),
            other => panic!("expected Parse for {xml:?}, got {other:?}"),
        }
    }
}

#[test]
fn urdf_without_joint3_names_joint3_and_the_file() -> TestResult {
    let xml = piper_xml()?;
    let start = xml.find("<joint name=\"joint3\"").ok_or("no joint3")?;
    let end = start + xml[start..].find("</joint>").ok_or("no </joint>")? + "</joint>".len();
    let without = format!("{}{}", &xml[..start], &xml[end..]);
    let d = RobotDescription::from_urdf_str(&without, FILE)?;
    let message = match ArmKinematics::piper(&d) {
        Err(e @ KinematicsError::Description(DescriptionError::MissingJoint { .. })) => {
            e.to_string()
        }
        other => panic!("expected MissingJoint, got {other:?}"),
    };
    assert!(
        message.contains(FILE) && message.contains("joint3"),
        "{message}"
    );
    match d.chain("base_link", "tcp") {
        Err(e @ DescriptionError::NoChain { .. }) => {
            assert!(e.to_string().contains("link3"), "{e}")
        }
        other => panic!("expected NoChain, got {other:?}"),
    }
    Ok(())
}

#[test]
fn mesh_geometry_is_unsupported() -> TestResult {
    let xml = edited(
        "<box size=\"0.33 0.05 0.06\"/>",
        "<mesh filename=\"link2.stl\"/>",
    )?;
    match RobotDescription::from_urdf_str(&xml, FILE) {
        Err(e @ DescriptionError::Unsupported { .. }) => {
            let message = e.to_string();
            assert!(
                message.contains(FILE) && message.contains("link2") && message.contains("mesh"),
                "{message}"
            );
        }
        other => panic!("expected Unsupported, got {other:?}"),
    }
    Ok(())
}

#[test]
fn continuous_joint_is_unsupported() -> TestResult {
    let xml = edited(
        "<joint name=\"joint6\" type=\"revolute\">",
        "<joint name=\"joint6\" type=\"continuous\">",
    )?;
    match RobotDescription::from_urdf_str(&xml, FILE) {
        Err(e @ DescriptionError::Unsupported { .. }) => {
            assert!(e.to_string().contains("joint6"), "{e}")
        }
        other => panic!("expected Unsupported, got {other:?}"),
    }
    Ok(())
}

/// Asserts that `xml` is rejected as `Invalid` with a message naming the file and every one of `words`.
fn assert_invalid(xml: &str, words: &[&str]) {
    match RobotDescription::from_urdf_str(xml, FILE) {
        Err(e @ DescriptionError::Invalid { .. }) => {
            let message = e.to_string();
            for word in words.iter().chain(&[FILE]) {
                assert!(message.contains(word), "`{word}` not in: {message}");
            }
        }
        other => panic!("expected Invalid naming {words:?}, got {other:?}"),
    }
}

#[test]
fn negative_mass_is_invalid_naming_link_and_field() -> TestResult {
    assert_invalid(
        &edited("<mass value=\"1.1\"/>", "<mass value=\"-1.1\"/>")?,
        &["link2", "mass"],
    );
    Ok(())
}

#[test]
fn inverted_limits_zero_axis_and_bad_numbers_are_invalid() -> TestResult {
    let limits = edited(
        "lower=\"-1.22\" upper=\"1.22\"",
        "lower=\"1.22\" upper=\"-1.22\"",
    )?;
    assert_invalid(&limits, &["joint5", "limit"]);
    let axis = edited(
        "<child link=\"link4\"/>\n    <axis xyz=\"0 0 1\"/>",
        "<child link=\"link4\"/>\n    <axis xyz=\"0 0 0\"/>",
    )?;
    assert_invalid(&axis, &["joint4", "axis"]);
    let infinite = edited("<origin xyz=\"0.28503 0 0\"", "<origin xyz=\"inf 0 0\"")?;
    assert_invalid(&infinite, &["joint3", "origin"]);
    let radius = edited("radius=\"0.045\"", "radius=\"0\"")?;
    assert_invalid(&radius, &["link1", "radius"]);
    Ok(())
}

#[test]
fn joints_must_name_existing_links_and_form_a_tree() -> TestResult {
    let dangling = edited("<child link=\"link4\"/>", "<child link=\"link44\"/>")?;
    match RobotDescription::from_urdf_str(&dangling, FILE) {
        Err(DescriptionError::MissingLink { link, .. }) => assert_eq!(link, "link44"),
        other => panic!("expected MissingLink, got {other:?}"),
    }
    let two_parents = edited("<child link=\"link8\"/>", "<child link=\"link7\"/>")?;
    assert_invalid(&two_parents, &["joint8", "link7"]);
    let cycle = edited("<parent link=\"base_link\"/>", "<parent link=\"link2\"/>")?;
    assert_invalid(&cycle, &["cycle"]);
    Ok(())
}

#[test]
fn the_built_in_description_is_the_workspace_file() -> TestResult {
    assert_eq!(
        piper_urdf_path(),
        std::path::Path::new("<built-in>/piper.urdf")
    );
    let built_in = torl_hw::assets::read_to_string(&piper_urdf_path())?;
    assert_eq!(built_in, piper_xml()?);
    assert_eq!(
        piper()?.joints.len(),
        RobotDescription::from_urdf_str(&piper_xml()?, FILE)?
            .joints
            .len()
    );
    Ok(())
}
