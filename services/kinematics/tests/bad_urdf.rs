//! Acceptance 5 (model half): a URDF with a loop, a missing joint, reversed limits — and the
//! other ways a description can be wrong — each fails to load with the typed error that
//! names the file, the element and the problem. Bad joint vectors are typed errors too.

use teleop_kinematics::{KinematicsError, Model, ModelError};

const FILE: &str = "test.urdf";

/// A three-link arm; `joints` replaces the joint section.
fn robot(links: &[&str], joints: &str) -> String {
    let links: String = links.iter().map(|l| format!("<link name=\"{l}\"/>")).collect();
    format!("<robot name=\"r\">{links}{joints}</robot>")
}

fn revolute(name: &str, parent: &str, child: &str) -> String {
    format!(
        "<joint name=\"{name}\" type=\"revolute\"><parent link=\"{parent}\"/><child link=\"{child}\"/>\
         <origin xyz=\"0 0 0.1\" rpy=\"0 0 0\"/><axis xyz=\"0 0 1\"/>\
         <limit lower=\"-1\" upper=\"1\" effort=\"10\" velocity=\"1\"/></joint>"
    )
}

fn load(text: &str) -> Result<Model, ModelError> {
    Model::from_urdf_str(text, FILE)
}

fn message(e: &ModelError) -> String {
    let m = e.to_string();
    assert!(m.starts_with(FILE), "error does not name the file: {m}");
    m
}

#[test]
fn a_valid_chain_loads() {
    let m = load(&robot(&["a", "b", "c"], &(revolute("j1", "a", "b") + &revolute("j2", "b", "c")))).expect("valid");
    assert_eq!(m.dof(), 2);
    assert_eq!(m.link(m.root()).name, "a");
}

#[test]
fn a_loop_is_rejected() {
    // Closing the chain back onto the root: every link has a parent, c → a → b → c.
    let text =
        robot(&["a", "b", "c"], &(revolute("j1", "a", "b") + &revolute("j2", "b", "c") + &revolute("j3", "c", "a")));
    let e = load(&text).expect_err("loop");
    assert!(matches!(&e, ModelError::Loop { joints, .. } if joints.len() == 3), "{e:?}");
    assert!(message(&e).contains("cycle"));
    // A link with two parents (a closed kinematic chain).
    let text = robot(
        &["a", "b", "c", "d"],
        &(revolute("j1", "a", "b") + &revolute("j2", "a", "c") + &revolute("j3", "b", "d") + &revolute("j4", "c", "d")),
    );
    let e = load(&text).expect_err("two parents");
    assert!(matches!(&e, ModelError::Loop { joints, .. } if joints == &["j3".to_string(), "j4".to_string()]), "{e:?}");
    assert!(message(&e).contains("'d'"));
    // A joint onto itself.
    let e = load(&robot(&["a"], &revolute("j", "a", "a"))).expect_err("self loop");
    assert!(matches!(e, ModelError::Loop { .. }));
}

#[test]
fn a_missing_joint_is_rejected() {
    // Link c is declared but no joint attaches it: the tree is missing a joint.
    let e = load(&robot(&["a", "b", "c"], &revolute("j1", "a", "b"))).expect_err("disconnected");
    assert!(matches!(&e, ModelError::Disconnected { link, root, .. } if link == "c" && root == "a"), "{e:?}");
    assert!(message(&e).contains("missing joint"));
    // A mimic of a joint that does not exist.
    let mimic = "<joint name=\"j2\" type=\"revolute\"><parent link=\"b\"/><child link=\"c\"/><axis xyz=\"0 0 1\"/>\
                 <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/><mimic joint=\"ghost\"/></joint>";
    let e = load(&robot(&["a", "b", "c"], &(revolute("j1", "a", "b") + mimic))).expect_err("missing mimic target");
    assert!(
        matches!(&e, ModelError::MissingJoint { joint, target, .. } if joint == "j2" && target == "ghost"),
        "{e:?}"
    );
    // A joint naming a link that is not defined.
    let e = load(&robot(&["a", "b"], &(revolute("j1", "a", "b") + &revolute("j2", "b", "nowhere"))))
        .expect_err("missing link");
    assert!(
        matches!(&e, ModelError::MissingLink { joint, role: "child", link, .. } if joint == "j2" && link == "nowhere"),
        "{e:?}"
    );
    // And at run time: asking for a joint or frame that does not exist.
    let m = load(&robot(&["a", "b"], &revolute("j1", "a", "b"))).expect("valid");
    assert_eq!(m.dof_index("j9"), Err(KinematicsError::UnknownJoint("j9".into())));
    assert_eq!(m.frame("zz"), Err(KinematicsError::UnknownFrame("zz".into())));
}

#[test]
fn reversed_limits_are_rejected() {
    let text =
        robot(&["a", "b"], &revolute("j1", "a", "b").replace("lower=\"-1\" upper=\"1\"", "lower=\"1\" upper=\"-1\""));
    let e = load(&text).expect_err("reversed");
    assert!(
        matches!(&e, ModelError::ReversedLimits { joint, lower, upper, .. } if joint == "j1" && *lower == 1.0 && *upper == -1.0),
        "{e:?}"
    );
    assert!(message(&e).contains("joint 'j1'"));
    // A revolute joint without <limit> has lower = upper = 0: rejected as empty.
    let text = robot(
        &["a", "b"],
        "<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 1\"/></joint>",
    );
    assert!(matches!(load(&text), Err(ModelError::EmptyLimits { .. }) | Err(ModelError::Parse { .. })));
}

#[test]
fn non_finite_numbers_are_rejected() {
    for (what, text) in [
        ("origin", revolute("j1", "a", "b").replace("xyz=\"0 0 0.1\"", "xyz=\"0 nan 0.1\"")),
        ("origin rpy", revolute("j1", "a", "b").replace("rpy=\"0 0 0\"", "rpy=\"0 inf 0\"")),
        ("limit", revolute("j1", "a", "b").replace("upper=\"1\"", "upper=\"inf\"")),
        ("axis", revolute("j1", "a", "b").replace("<axis xyz=\"0 0 1\"/>", "<axis xyz=\"0 0 NaN\"/>")),
    ] {
        let e = load(&robot(&["a", "b"], &text)).expect_err(what);
        assert!(matches!(&e, ModelError::NonFinite { element, .. } if element.contains("joint 'j1'")), "{what}: {e:?}");
    }
    let link = "<link name=\"b\"><collision><origin xyz=\"0 0 0\"/><geometry><sphere radius=\"-0.1\"/></geometry></collision></link>";
    let e = load(&format!("<robot name=\"r\"><link name=\"a\"/>{link}{}</robot>", revolute("j1", "a", "b")))
        .expect_err("radius");
    assert!(matches!(&e, ModelError::InvalidGeometry { link, .. } if link == "b"), "{e:?}");
    let link = "<link name=\"b\"><inertial><mass value=\"-1\"/><inertia ixx=\"1\" ixy=\"0\" ixz=\"0\" iyy=\"1\" iyz=\"0\" izz=\"1\"/></inertial></link>";
    let e = load(&format!("<robot name=\"r\"><link name=\"a\"/>{link}{}</robot>", revolute("j1", "a", "b")))
        .expect_err("mass");
    assert!(matches!(&e, ModelError::InvalidInertial { link, .. } if link == "b"), "{e:?}");
}

#[test]
fn other_structural_errors() {
    let e = load(&robot(&["a", "a"], "")).expect_err("duplicate link");
    assert!(matches!(&e, ModelError::DuplicateLink { name, .. } if name == "a"));
    let e = load(&robot(&["a", "b", "c"], &(revolute("j", "a", "b") + &revolute("j", "b", "c"))))
        .expect_err("duplicate joint");
    assert!(matches!(&e, ModelError::DuplicateJoint { name, .. } if name == "j"));
    let e =
        load(&robot(&["a", "b"], &revolute("j1", "a", "b").replace("0 0 1\"/>", "0 0 0\"/>"))).expect_err("zero axis");
    assert!(matches!(e, ModelError::ZeroAxis { .. }));
    let e = load(&robot(&["a", "b"], &revolute("j1", "a", "b").replace("revolute", "floating"))).expect_err("floating");
    assert!(matches!(e, ModelError::Unsupported { .. }));
    assert!(matches!(load("<robot name=\"r\"></robot>"), Err(ModelError::NoLinks { .. })));
    assert!(matches!(load("<robot name=\"r\"><link"), Err(ModelError::Parse { .. })));
    let e = Model::from_urdf_file("does/not/exist.urdf").expect_err("no file");
    assert!(matches!(&e, ModelError::Io { file, .. } if file == "does/not/exist.urdf"));
}

#[test]
fn bad_joint_vectors_are_typed_errors() {
    let m = Model::ur5_allegro().expect("model");
    let mut poses = m.new_poses();
    assert_eq!(
        m.forward_kinematics(&[0.0; 6], &mut poses),
        Err(KinematicsError::WrongJointCount { expected: 22, got: 6 })
    );
    let mut q = m.reference_configuration();
    q[3] = f64::NAN;
    assert!(matches!(m.forward_kinematics(&q, &mut poses), Err(KinematicsError::NonFiniteJoint { index: 3, .. })));
    q[3] = f64::INFINITY;
    assert!(matches!(m.forward_kinematics(&q, &mut poses), Err(KinematicsError::NonFiniteJoint { index: 3, .. })));
    let mut small = Model::ur5().expect("ur5").new_poses();
    assert!(matches!(
        m.forward_kinematics(&m.reference_configuration(), &mut small),
        Err(KinematicsError::WrongBufferSize { .. })
    ));
}

#[test]
fn committed_files_load_from_disk() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../urdf");
    for file in ["ur5.urdf", "allegro_right.urdf", "ur5_allegro.urdf"] {
        let m = Model::from_urdf_file(dir.join(file)).unwrap_or_else(|e| panic!("{e}"));
        assert!(m.dof() == 6 || m.dof() == 16 || m.dof() == 22);
    }
}
