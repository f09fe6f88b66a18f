//! Bad RTDE input at both ends: the twin's server and the UR5 driver take truncated,
//! oversized and unknown packages, unknown variables, and peers vanishing mid-stream,
//! without crashing; each keeps serving (or reconnects) afterwards.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use teleop_rtde::recipe::{IN_USE, NOT_FOUND};
use teleop_rtde::{ClientPackage, FrameDecoder, Recipe, ServerPackage, Value, variables};
use teleop_sim::ur_controller::UrControllerConfig;
use teleop_sim::ur_controller::service::{TwinService, TwinServiceConfig};
use teleop_ur5::{DriverEvent, Ur5Driver, Ur5DriverConfig};

const WAIT: Duration = Duration::from_secs(60);

struct Client {
    s: TcpStream,
    d: FrameDecoder,
}

impl Client {
    fn connect(addr: &str) -> Client {
        let s = TcpStream::connect((addr, teleop_rtde::RTDE_PORT)).expect("connect");
        s.set_read_timeout(Some(Duration::from_millis(100))).expect("timeout");
        Client { s, d: FrameDecoder::new(65535) }
    }
    fn raw(&mut self, b: &[u8]) {
        self.s.write_all(b).expect("write");
    }
    fn send(&mut self, p: &ClientPackage) {
        let mut out = Vec::new();
        p.encode(&mut out).expect("encode");
        self.raw(&out);
    }
    /// The next reply of type `kind`, skipping data and text.
    fn expect(&mut self, kind: u8) -> ServerPackage {
        let t0 = Instant::now();
        let mut buf = [0u8; 4096];
        loop {
            while let Ok(Some(f)) = self.d.next_frame() {
                if f.kind == kind {
                    return ServerPackage::decode(&f).expect("valid reply");
                }
            }
            assert!(t0.elapsed() < WAIT, "no reply '{}'", kind as char);
            match self.s.read(&mut buf) {
                Ok(0) => panic!("server closed"),
                Ok(n) => self.d.push(&buf[..n]),
                Err(_) => {}
            }
        }
    }
    fn negotiate(&mut self) {
        self.send(&ClientPackage::RequestProtocolVersion(2));
        assert_eq!(self.expect(b'V'), ServerPackage::ProtocolVersionAccepted(true));
    }
}

fn twin(address: &str) -> (teleop_sim::runner::Runner, teleop_sim::ur_controller::UrController) {
    let cfg = TwinServiceConfig {
        controller: UrControllerConfig { address: address.parse().expect("address"), ..UrControllerConfig::default() },
        ..TwinServiceConfig::default()
    };
    TwinService::start(&cfg).expect("twin")
}

#[test]
fn the_twins_rtde_server_survives_bad_input() {
    let addr = "127.0.0.81";
    let (runner, controller) = twin(addr);

    // Truncated package, then the client vanishes.
    let mut c = Client::connect(addr);
    c.raw(&[0, 40, b'O', 0x40, 0x5f]);
    drop(c);

    // Oversized package: skipped with a text message; the stream goes on.
    let mut c = Client::connect(addr);
    let mut big = vec![0u8; 10_000];
    big[..3].copy_from_slice(&[(10_000u16 >> 8) as u8, (10_000u16 & 0xff) as u8, b'U']);
    c.raw(&big);
    let ServerPackage::TextMessage { message, .. } = c.expect(b'M') else { panic!("no text") };
    assert!(message.contains("skipped"), "{message}");
    c.negotiate();

    // Unknown package type and undecodable payloads: refused, the connection lives.
    c.raw(&[0, 4, b'Z', 1]);
    c.raw(&[0, 4, b'V', 1]);
    c.negotiate();

    // Unknown fields: NOT_FOUND and recipe 0.
    let names = vec!["actual_q".to_string(), "bogus_variable".to_string()];
    c.send(&ClientPackage::SetupOutputs { frequency_hz: 125.0, names });
    let ServerPackage::SetupOutputsReply { recipe_id, types } = c.expect(b'O') else { panic!("reply") };
    assert_eq!((recipe_id, types[1].as_str()), (0, NOT_FOUND));
    c.send(&ClientPackage::SetupInputs { names: vec!["input_int_register_99".into()] });
    let ServerPackage::SetupInputsReply { recipe_id, types } = c.expect(b'I') else { panic!("reply") };
    assert_eq!((recipe_id, types[0].as_str()), (0, NOT_FOUND));
    // Too high a frequency is refused.
    c.send(&ClientPackage::SetupOutputs { frequency_hz: 1000.0, names: vec!["actual_q".into()] });
    assert!(matches!(c.expect(b'O'), ServerPackage::SetupOutputsReply { recipe_id: 0, .. }));

    // A valid input recipe; another client asking for the same register gets IN_USE.
    let reg = vec![variables::input_int(30)];
    c.send(&ClientPackage::SetupInputs { names: reg.clone() });
    let ServerPackage::SetupInputsReply { recipe_id, types } = c.expect(b'I') else { panic!("reply") };
    let input = Recipe::from_reply(&reg, recipe_id, &types).expect("input recipe");
    let mut other = Client::connect(addr);
    other.negotiate();
    other.send(&ClientPackage::SetupInputs { names: reg.clone() });
    let ServerPackage::SetupInputsReply { recipe_id: other_id, types } = other.expect(b'I') else { panic!("reply") };
    assert_eq!((other_id, types[0].as_str()), (0, IN_USE));

    // Data package of the wrong length: refused, the register unchanged.
    let out_names = vec!["timestamp".to_string(), variables::input_int(30)];
    c.send(&ClientPackage::SetupOutputs { frequency_hz: 125.0, names: out_names.clone() });
    let ServerPackage::SetupOutputsReply { recipe_id, types } = c.expect(b'O') else { panic!("reply") };
    let output = Recipe::from_reply(&out_names, recipe_id, &types).expect("output recipe");
    c.send(&ClientPackage::Start);
    assert_eq!(c.expect(b'S'), ServerPackage::StartAccepted(true));
    let bad_before = controller.stats().rtde_bad_packages;
    c.send(&ClientPackage::Data { recipe_id: input.id, payload: vec![0, 0, 7] });
    c.send(&ClientPackage::Data { recipe_id: 77, payload: vec![0, 0, 0, 7] });
    let mut good = Vec::new();
    input.encode_package(&[Value::Int32(42)], &mut good).expect("encode");
    c.raw(&good);
    let t0 = Instant::now();
    let mut values = Vec::new();
    loop {
        let ServerPackage::Data { recipe_id, payload } = c.expect(b'U') else { panic!("data") };
        let mut full = vec![recipe_id];
        full.extend_from_slice(&payload);
        output.decode_payload(&full, &mut values).expect("decodes");
        if values[1] == Value::Int32(42) {
            break;
        }
        assert_ne!(values[1], Value::Int32(7), "a malformed package was applied");
        assert!(t0.elapsed() < WAIT);
    }
    assert!(controller.stats().rtde_bad_packages >= bad_before + 2);

    // A size below the header ends that stream only; the client vanishing mid-stream (it
    // stops reading while data flows) does not stop the server.
    c.raw(&[0, 1, b'S']);
    drop(c);
    drop(other);
    std::thread::sleep(Duration::from_millis(300));
    let mut fresh = Client::connect(addr);
    fresh.negotiate();
    fresh.send(&ClientPackage::GetUrControlVersion);
    assert!(matches!(fresh.expect(b'v'), ServerPackage::UrControlVersion { major: 3, .. }));
    assert!(controller.stats().rtde_fatal_streams >= 1);
    controller.stop();
    runner.stop();
}

/// A scripted controller for the driver: answers the setup properly, then misbehaves.
fn misbehaving_controller(listener: &TcpListener) {
    let (mut s, _) = listener.accept().expect("driver connects");
    s.set_read_timeout(Some(Duration::from_millis(100))).expect("timeout");
    let mut d = FrameDecoder::new(65535);
    let mut buf = [0u8; 4096];
    let mut output: Option<Recipe> = None;
    let mut inputs = 0u8;
    let t0 = Instant::now();
    let reply = |s: &mut TcpStream, p: ServerPackage| {
        let mut out = Vec::new();
        p.encode(&mut out).expect("encode");
        s.write_all(&out).expect("write");
    };
    'setup: loop {
        assert!(t0.elapsed() < WAIT, "driver did not finish its setup");
        if let Ok(n) = s.read(&mut buf) {
            assert!(n > 0, "driver hung up during setup");
            d.push(&buf[..n]);
        }
        while let Ok(Some(f)) = d.next_frame() {
            match ClientPackage::decode(&f).expect("the driver sends valid packages") {
                ClientPackage::RequestProtocolVersion(2) => reply(&mut s, ServerPackage::ProtocolVersionAccepted(true)),
                ClientPackage::GetUrControlVersion => {
                    reply(&mut s, ServerPackage::UrControlVersion { major: 3, minor: 15, bugfix: 7, build: 1 })
                }
                ClientPackage::SetupOutputs { names, .. } => {
                    let types: Vec<_> =
                        names.iter().map(|n| variables::output_type(n).expect("known").name().to_owned()).collect();
                    output = Some(Recipe::from_reply(&names, 1, &types).expect("recipe"));
                    reply(&mut s, ServerPackage::SetupOutputsReply { recipe_id: 1, types });
                }
                ClientPackage::SetupInputs { names } => {
                    inputs += 1;
                    let types =
                        names.iter().map(|n| variables::input_type(n).expect("known").name().to_owned()).collect();
                    reply(&mut s, ServerPackage::SetupInputsReply { recipe_id: inputs, types });
                }
                ClientPackage::Start => {
                    reply(&mut s, ServerPackage::StartAccepted(true));
                    break 'setup;
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    let output = output.expect("output recipe");
    let values: Vec<Value> = output.types.iter().map(|t| t.zero()).collect();
    let mut good = Vec::new();
    output.encode_package(&values, &mut good).expect("encode");
    // A valid package, a truncated one (short payload), an oversized one, an unknown type,
    // then another valid one, then the controller vanishes mid-stream.
    s.write_all(&good).expect("write");
    let mut short = good.clone();
    short.truncate(good.len() - 8);
    let n = short.len() as u16;
    short[..2].copy_from_slice(&n.to_be_bytes());
    s.write_all(&short).expect("write");
    let mut big = vec![0u8; 60_000];
    big[..3].copy_from_slice(&[(60_000u16 >> 8) as u8, (60_000u16 & 0xff) as u8, b'U']);
    s.write_all(&big).expect("write");
    s.write_all(&[0, 5, b'Z', 1, 2]).expect("write");
    s.write_all(&good).expect("write");
    std::thread::sleep(Duration::from_millis(200));
}

#[test]
fn the_driver_survives_a_misbehaving_controller_and_reconnects() {
    let listener = TcpListener::bind(("127.0.0.82", teleop_rtde::RTDE_PORT)).expect("bind");
    let cfg = Ur5DriverConfig {
        host: "127.0.0.82".into(),
        use_dashboard: false,
        reconnect_initial_ms: 50,
        ..Ur5DriverConfig::default()
    };
    let driver = Ur5Driver::start(cfg).expect("driver");
    let mut events = driver.take_events().expect("events");
    let server = std::thread::spawn(move || {
        misbehaving_controller(&listener);
        listener
    });
    let listener = server.join().expect("scripted controller ran");
    let mut seen = Vec::new();
    let t0 = Instant::now();
    while !seen.iter().any(|e| matches!(e, DriverEvent::Disconnected { .. })) {
        assert!(t0.elapsed() < WAIT, "no disconnection event: {seen:?}");
        match events.try_recv() {
            Ok(e) => seen.push(e),
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
    assert!(matches!(seen[0], DriverEvent::Connected { version: (3, 15, 7, 1), .. }), "{seen:?}");
    assert!(driver.stats().state_packages >= 2, "valid packages around the bad ones were read: {:?}", driver.stats());
    assert!(!driver.is_ready(), "no program ran on the scripted controller");
    // The driver tries again on its own.
    listener.set_nonblocking(false).expect("blocking");
    let (again, _) = listener.accept().expect("the driver reconnects");
    drop(again);
    driver.shutdown();
}
