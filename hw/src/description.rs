//! A typed, validated robot description read from URDF.
//!
//! The simulator builds its bodies and joints from this, and the kinematics builds its chain from it, so
//! neither needs to know URDF or depend on `urdf-rs`. Everything is checked once, here: bad files give a
//! [`DescriptionError`] that names the file and the offending joint, link or field, never a panic.
//! Only what we model is accepted: revolute, prismatic and fixed joints, and box / cylinder / sphere
//! collision shapes. Visuals are ignored (they equal the collisions in our scenes).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// Path of the built-in Piper description, `<built-in>/piper.urdf`: the copy of the workspace's
/// `scenes/piper.urdf` compiled into the binary, which [`RobotDescription::from_urdf_file`] reads
/// without touching the file system (see [`crate::assets`]).
pub fn piper_urdf_path() -> PathBuf {
    crate::assets::builtin_path("piper.urdf")
}

/// Why a robot description could not be read or a query on it failed.
#[derive(Debug, thiserror::Error)]
pub enum DescriptionError {
    /// The file could not be read.
    #[error("cannot read robot description {}: {source}", .path.display())]
    Io {
        /// The file that was asked for.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The text is not well-formed URDF (as judged by `urdf-rs`).
    #[error("{file}: not a valid URDF: {message}")]
    Parse {
        /// The file (or other source name) being parsed.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// No joint of that name.
    #[error("{file}: no joint named `{joint}`")]
    MissingJoint {
        /// The description's source file.
        file: String,
        /// The joint that was asked for.
        joint: String,
    },
    /// No link of that name (asked for, or named by a joint).
    #[error("{file}: no link named `{link}`")]
    MissingLink {
        /// The description's source file.
        file: String,
        /// The link that was asked for.
        link: String,
    },
    /// The two links are not connected parent-to-child.
    #[error("{file}: no chain from link `{from}` to link `{to}`: link `{at}` has no parent joint")]
    NoChain {
        /// The description's source file.
        file: String,
        /// The start (ancestor) link.
        from: String,
        /// The end (descendant) link.
        to: String,
        /// The link where walking up from `to` stopped.
        at: String,
    },
    /// A URDF feature we do not model.
    #[error("{file}: unsupported {element}: {detail}")]
    Unsupported {
        /// The description's source file.
        file: String,
        /// Which element (e.g. "link `link2` collision 0 geometry").
        element: String,
        /// What was found.
        detail: String,
    },
    /// A value that is out of range or not finite.
    #[error("{file}: invalid {field}: {detail}")]
    Invalid {
        /// The description's source file.
        file: String,
        /// Which field (e.g. "link `link2` inertial mass").
        field: String,
        /// What is wrong with it.
        detail: String,
    },
}

/// A robot: its links and the joints connecting them (a tree).
#[derive(Debug, Clone)]
pub struct RobotDescription {
    /// The `<robot name>`.
    pub name: String,
    /// Where it was read from, used in error messages.
    pub source: String,
    /// All links, in file order.
    pub links: Vec<LinkDesc>,
    /// All joints, in file order.
    pub joints: Vec<JointDesc>,
}

/// One rigid body.
#[derive(Debug, Clone)]
pub struct LinkDesc {
    /// Link name.
    pub name: String,
    /// Mass in kg; 0 when the link has no `<inertial>`.
    pub mass_kg: f64,
    /// Centre of mass in the link frame, m.
    pub com_m: [f64; 3],
    /// Principal moments of inertia about the centre of mass, along the axes of `inertia_frame`, kg·m².
    pub inertia_diag_kgm2: [f64; 3],
    /// Orientation of the principal axes in the link frame (URDF `<inertial><origin rpy>`); identity when
    /// absent.
    pub inertia_frame: UnitQuaternion<f64>,
    /// Collision shapes, in the link frame.
    pub collisions: Vec<ShapeDesc>,
}

/// A primitive shape placed in its link's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeDesc {
    /// Pose of the shape's own frame in the link frame.
    pub origin: Isometry3<f64>,
    /// The shape, centred on its own frame.
    pub geometry: Geometry,
}

/// A primitive shape, centred on its frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// Box with full edge lengths along x, y, z, m.
    Box {
        /// Full edge lengths, m.
        size_m: [f64; 3],
    },
    /// Cylinder along the local z axis (as in URDF).
    Cylinder {
        /// Radius, m.
        radius_m: f64,
        /// Full length along z, m.
        length_m: f64,
    },
    /// Sphere.
    Sphere {
        /// Radius, m.
        radius_m: f64,
    },
}

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, position in rad.
    Revolute,
    /// Translation along the axis, position in m.
    Prismatic,
    /// No motion.
    Fixed,
}

/// One joint: child frame = parent frame · `origin` · motion(q) along `axis`.
#[derive(Debug, Clone)]
pub struct JointDesc {
    /// Joint name.
    pub name: String,
    /// Revolute, prismatic or fixed.
    pub kind: JointKind,
    /// Parent link name.
    pub parent: String,
    /// Child link name.
    pub child: String,
    /// Joint frame in the parent link frame (URDF `<origin>`; rpy is fixed-axis, R = Rz·Ry·Rx).
    pub origin: Isometry3<f64>,
    /// Motion axis in the joint frame (unit). Fixed joints: as given, or +x when absent or zero.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit, rad or m; 0 for fixed joints.
    pub lower: f64,
    /// Upper position limit, rad or m; 0 for fixed joints.
    pub upper: f64,
    /// Effort limit, N·m or N; 0 for fixed joints.
    pub effort: f64,
    /// Velocity limit, rad/s or m/s; 0 for fixed joints.
    pub velocity: f64,
}

impl JointDesc {
    /// Child link frame in the parent link frame at joint position `q` (rad or m; ignored when fixed).
    pub fn transform(&self, q: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Revolute => self.origin * UnitQuaternion::from_axis_angle(&self.axis, q),
            JointKind::Prismatic => self.origin * Translation3::from(self.axis.into_inner() * q),
            JointKind::Fixed => self.origin,
        }
    }
}

impl RobotDescription {
    /// Reads and validates a URDF file (a `<built-in>/NAME` path reads the built-in copy).
    pub fn from_urdf_file(path: &Path) -> Result<Self, DescriptionError> {
        let xml = crate::assets::read_to_string(path).map_err(|source| DescriptionError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_urdf_str(&xml, &path.display().to_string())
    }

    /// Parses and validates URDF text; `source` names it in errors.
    pub fn from_urdf_str(xml: &str, source: &str) -> Result<Self, DescriptionError> {
        let robot = urdf_rs::read_from_string(xml).map_err(|e| DescriptionError::Parse {
            file: source.to_owned(),
            message: e.to_string(),
        })?;
        let cx = Ctx { file: source };
        let links = robot
            .links
            .iter()
            .map(|l| cx.link(l))
            .collect::<Result<Vec<_>, _>>()?;
        let joints = robot
            .joints
            .iter()
            .map(|j| cx.joint(j))
            .collect::<Result<Vec<_>, _>>()?;
        let description = Self {
            name: robot.name,
            source: source.to_owned(),
            links,
            joints,
        };
        description.check_tree()?;
        Ok(description)
    }

    /// The joint called `name`.
    pub fn joint(&self, name: &str) -> Result<&JointDesc, DescriptionError> {
        self.joints
            .iter()
            .find(|j| j.name == name)
            .ok_or_else(|| DescriptionError::MissingJoint {
                file: self.source.clone(),
                joint: name.to_owned(),
            })
    }

    /// The link called `name`.
    pub fn link(&self, name: &str) -> Result<&LinkDesc, DescriptionError> {
        self.links
            .iter()
            .find(|l| l.name == name)
            .ok_or_else(|| self.missing_link(name))
    }

    /// The joints from `from_link` down to `to_link`, in order from `from_link`.
    pub fn chain(
        &self,
        from_link: &str,
        to_link: &str,
    ) -> Result<Vec<&JointDesc>, DescriptionError> {
        self.link(from_link)?;
        self.link(to_link)?;
        let mut chain = Vec::new();
        let mut at = to_link;
        // The tree check guarantees one parent per link and no cycles, so this ends.
        while at != from_link {
            let joint = self
                .parent_joint(at)
                .ok_or_else(|| DescriptionError::NoChain {
                    file: self.source.clone(),
                    from: from_link.to_owned(),
                    to: to_link.to_owned(),
                    at: at.to_owned(),
                })?;
            chain.push(joint);
            at = &joint.parent;
        }
        chain.reverse();
        Ok(chain)
    }

    fn parent_joint(&self, link: &str) -> Option<&JointDesc> {
        self.joints.iter().find(|j| j.child == link)
    }

    fn missing_link(&self, link: &str) -> DescriptionError {
        DescriptionError::MissingLink {
            file: self.source.clone(),
            link: link.to_owned(),
        }
    }

    fn invalid(&self, field: String, detail: &str) -> DescriptionError {
        DescriptionError::Invalid {
            file: self.source.clone(),
            field,
            detail: detail.to_owned(),
        }
    }

    /// Unique names, joints naming existing links, one parent per link, no cycles.
    fn check_tree(&self) -> Result<(), DescriptionError> {
        for (i, link) in self.links.iter().enumerate() {
            if self.links[..i].iter().any(|l| l.name == link.name) {
                return Err(self.invalid(format!("link `{}` name", link.name), "duplicate"));
            }
        }
        for (i, joint) in self.joints.iter().enumerate() {
            let earlier = &self.joints[..i];
            if earlier.iter().any(|j| j.name == joint.name) {
                return Err(self.invalid(format!("joint `{}` name", joint.name), "duplicate"));
            }
            self.link(&joint.parent)?;
            self.link(&joint.child)?;
            if earlier.iter().any(|j| j.child == joint.child) {
                let detail = format!("link `{}` has more than one parent joint", joint.child);
                return Err(self.invalid(format!("joint `{}` child", joint.name), &detail));
            }
        }
        self.links
            .iter()
            .try_for_each(|l| self.check_acyclic(&l.name))
    }

    fn check_acyclic(&self, link: &str) -> Result<(), DescriptionError> {
        let mut at = link;
        for _ in 0..=self.joints.len() {
            match self.parent_joint(at) {
                Some(joint) => at = &joint.parent,
                None => return Ok(()),
            }
        }
        let detail = "its ancestors form a cycle";
        Err(self.invalid(format!("link `{link}` parent"), detail))
    }
}

/// Conversion context: the source name for errors.
struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn invalid(&self, field: impl Into<String>, detail: impl Into<String>) -> DescriptionError {
        DescriptionError::Invalid {
            file: self.file.to_owned(),
            field: field.into(),
            detail: detail.into(),
        }
    }

    fn unsupported(
        &self,
        element: impl Into<String>,
        detail: impl Into<String>,
    ) -> DescriptionError {
        DescriptionError::Unsupported {
            file: self.file.to_owned(),
            element: element.into(),
            detail: detail.into(),
        }
    }

    fn finite<const N: usize>(
        &self,
        field: &str,
        v: [f64; N],
    ) -> Result<[f64; N], DescriptionError> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(v)
        } else {
            Err(self.invalid(field, format!("{v:?} is not finite")))
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, DescriptionError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(field, format!("{v} must be finite and > 0")))
        }
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<f64, DescriptionError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(field, format!("{v} must be finite and >= 0")))
        }
    }

    fn pose(&self, field: &str, pose: &urdf_rs::Pose) -> Result<Isometry3<f64>, DescriptionError> {
        let [x, y, z] = self.finite(&format!("{field} xyz"), pose.xyz.0)?;
        let [roll, pitch, yaw] = self.finite(&format!("{field} rpy"), pose.rpy.0)?;
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        ))
    }

    fn link(&self, link: &urdf_rs::Link) -> Result<LinkDesc, DescriptionError> {
        let at = format!("link `{}`", link.name);
        let inertial = &link.inertial;
        let mass_kg = self.non_negative(&format!("{at} inertial mass"), inertial.mass.value)?;
        let frame = self.pose(&format!("{at} inertial origin"), &inertial.origin)?;
        let inertia_diag_kgm2 = self.inertia(&at, &inertial.inertia)?;
        let collisions = link
            .collision
            .iter()
            .enumerate()
            .map(|(i, c)| self.shape(&format!("{at} collision {i}"), c))
            .collect::<Result<_, _>>()?;
        Ok(LinkDesc {
            name: link.name.clone(),
            mass_kg,
            com_m: frame.translation.vector.into(),
            inertia_diag_kgm2,
            inertia_frame: frame.rotation,
            collisions,
        })
    }

    fn inertia(&self, at: &str, i: &urdf_rs::Inertia) -> Result<[f64; 3], DescriptionError> {
        let off_diagonal = self.finite(&format!("{at} inertia"), [i.ixy, i.ixz, i.iyz])?;
        if off_diagonal != [0.0; 3] {
            let detail = "non-zero products of inertia (ixy, ixz, iyz must be 0)";
            return Err(self.unsupported(format!("{at} inertia"), detail));
        }
        let field = |axis: &str| format!("{at} inertia {axis}");
        Ok([
            self.non_negative(&field("ixx"), i.ixx)?,
            self.non_negative(&field("iyy"), i.iyy)?,
            self.non_negative(&field("izz"), i.izz)?,
        ])
    }

    fn shape(&self, at: &str, c: &urdf_rs::Collision) -> Result<ShapeDesc, DescriptionError> {
        Ok(ShapeDesc {
            origin: self.pose(&format!("{at} origin"), &c.origin)?,
            geometry: self.geometry(&format!("{at} geometry"), &c.geometry)?,
        })
    }

    fn geometry(&self, at: &str, g: &urdf_rs::Geometry) -> Result<Geometry, DescriptionError> {
        let field = |name: &str| format!("{at} {name}");
        match g {
            urdf_rs::Geometry::Box { size } => {
                let [x, y, z] = size.0;
                let size_m = [
                    self.positive(&field("size x"), x)?,
                    self.positive(&field("size y"), y)?,
                    self.positive(&field("size z"), z)?,
                ];
                Ok(Geometry::Box { size_m })
            }
            urdf_rs::Geometry::Cylinder { radius, length } => Ok(Geometry::Cylinder {
                radius_m: self.positive(&field("radius"), *radius)?,
                length_m: self.positive(&field("length"), *length)?,
            }),
            urdf_rs::Geometry::Sphere { radius } => Ok(Geometry::Sphere {
                radius_m: self.positive(&field("radius"), *radius)?,
            }),
            urdf_rs::Geometry::Capsule { .. } => Err(self.unsupported(at, "capsule")),
            urdf_rs::Geometry::Mesh { filename, .. } => Err(self.unsupported(
                at,
                format!("mesh `{filename}` (use box, cylinder or sphere)"),
            )),
        }
    }

    fn joint(&self, j: &urdf_rs::Joint) -> Result<JointDesc, DescriptionError> {
        let at = format!("joint `{}`", j.name);
        let kind = match j.joint_type {
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            ref other => {
                let detail = format!("type {other:?} (use revolute, prismatic or fixed)");
                return Err(self.unsupported(at, detail));
            }
        };
        let origin = self.pose(&format!("{at} origin"), &j.origin)?;
        let axis = self.axis(&at, kind, j.axis.xyz.0)?;
        let [lower, upper, effort, velocity] = match kind {
            JointKind::Fixed => [0.0; 4],
            JointKind::Revolute | JointKind::Prismatic => self.limits(&at, &j.limit)?,
        };
        Ok(JointDesc {
            name: j.name.clone(),
            kind,
            parent: j.parent.link.clone(),
            child: j.child.link.clone(),
            origin,
            axis,
            lower,
            upper,
            effort,
            velocity,
        })
    }

    fn axis(
        &self,
        at: &str,
        kind: JointKind,
        xyz: [f64; 3],
    ) -> Result<Unit<Vector3<f64>>, DescriptionError> {
        let field = format!("{at} axis");
        let axis = Unit::try_new(Vector3::from(self.finite(&field, xyz)?), 1e-9);
        match (axis, kind) {
            (Some(axis), _) => Ok(axis),
            (None, JointKind::Fixed) => Ok(Vector3::x_axis()),
            (None, _) => Err(self.invalid(field, format!("{xyz:?} has zero length"))),
        }
    }

    fn limits(&self, at: &str, l: &urdf_rs::JointLimit) -> Result<[f64; 4], DescriptionError> {
        let field = format!("{at} limit");
        let [lower, upper] = self.finite(&field, [l.lower, l.upper])?;
        if lower > upper {
            return Err(self.invalid(field, format!("lower {lower} > upper {upper}")));
        }
        let effort = self.non_negative(&format!("{field} effort"), l.effort)?;
        let velocity = self.non_negative(&format!("{field} velocity"), l.velocity)?;
        Ok([lower, upper, effort, velocity])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    #[test]
    fn nalgebra_euler_angles_are_urdf_fixed_axis_rpy() {
        let (roll, pitch, yaw) = (0.3, -0.7, 1.9);
        let urdf = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let ours = Rotation3::from_euler_angles(roll, pitch, yaw);
        let diff: Matrix3<f64> = urdf.matrix() - ours.matrix();
        assert!(diff.norm() < 1e-12, "{diff}");
    }

    #[test]
    fn revolute_transform_rotates_about_axis_after_origin() {
        let joint = JointDesc {
            name: "j".into(),
            kind: JointKind::Revolute,
            parent: "a".into(),
            child: "b".into(),
            origin: Isometry3::translation(0.0, 0.0, 1.0),
            axis: Vector3::z_axis(),
            lower: -1.0,
            upper: 1.0,
            effort: 1.0,
            velocity: 1.0,
        };
        let p = joint.transform(std::f64::consts::FRAC_PI_2) * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!(
            (p - nalgebra::Point3::new(0.0, 1.0, 1.0)).norm() < 1e-12,
            "{p}"
        );
    }
}
