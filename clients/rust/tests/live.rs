//! Against real servers: `$RLBENCH_PYTHON -m rlbench_server` over pipes, ipc and tcp with CURVE.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rlbench::{Array, Batch, Error, Evaluation, Options, Space};

fn python() -> String {
    std::env::var("RLBENCH_PYTHON").unwrap_or_else(|_| "../../.venv/bin/python".into())
}

fn server_command(problem: &str, extra: &[&str]) -> Vec<String> {
    let mut command = vec![
        python(),
        "-m".into(),
        "rlbench_server".into(),
        "serve".into(),
        problem.into(),
    ];
    command.extend(extra.iter().map(|word| word.to_string()));
    command
}

/// A listening server, stopped when dropped.
struct Listener {
    child: Child,
    address: String,
}

impl Listener {
    fn start(problem: &str, extra: &[&str]) -> Listener {
        let command = server_command(problem, extra);
        let mut child = Command::new(&command[0])
            .args(&command[1..])
            .stdout(Stdio::piped())
            .spawn()
            .expect("the server starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .expect("the bound address");
        Listener {
            child,
            address: line.trim().to_owned(),
        }
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn scratch(name: &str) -> PathBuf {
    let folder = std::env::temp_dir().join(format!("rlbench-rust-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&folder);
    std::fs::create_dir_all(&folder).unwrap();
    folder
}

/// (public, secret) of a fresh key pair made by `rlbench keygen`.
fn keygen(folder: &Path, name: &str) -> (String, String) {
    let status = Command::new(python())
        .args(["-m", "rlbench_server", "keygen"])
        .arg(folder)
        .arg(name)
        .stdout(Stdio::null())
        .status()
        .expect("keygen runs");
    assert!(status.success());
    let text = std::fs::read_to_string(folder.join(format!("{name}.key_secret"))).unwrap();
    let key = |field: &str| {
        let line = text
            .lines()
            .find(|line| line.trim().starts_with(field))
            .expect("a key line");
        line.split('"').nth(1).expect("a quoted key").to_owned()
    };
    (key("public-key"), key("secret-key"))
}

#[test]
fn a_spawned_explicit_session_makes_every_call() {
    let mut session = Options::new()
        .access("explicit")
        .spawn(&server_command("kakade-two-state-v1", &["--episodes", "2"]))
        .unwrap();
    assert_eq!(
        session.state_space(),
        Some(&Space::Discrete { n: 2, start: 0 })
    );
    let tables = session.tables().unwrap();
    assert_eq!(tables.num_states, 2);
    assert!(matches!(session.factored(), Err(Error::InvalidArgument(_))));
    let started = session.start_count(3).unwrap();
    assert_eq!(started.states.len(), 3);
    let states = Batch::from(Array::vector(vec![0i64; 2]));
    let actions = Batch::from(Array::vector(vec![1i64, 0]));
    let seeded = session.sample(&states, &actions, Some(&[1, 2])).unwrap();
    let again = session.sample(&states, &actions, Some(&[1, 2])).unwrap();
    assert_eq!(
        (seeded.states, seeded.rewards),
        (again.states, again.rewards)
    );
    let bad = Batch::from(Array::vector(vec![5i64, 0]));
    let error = session.sample(&states, &bad, None).unwrap_err();
    assert!(matches!(error, Error::OutOfRange(_)) && !error.is_fatal());
    session.reset(Some(&[0])).unwrap();
    session
        .step(&Batch::from(Array::vector(vec![0i64])))
        .unwrap();
    session.ping().unwrap();
    let Evaluation::Observe(observe) = session.begin_evaluation().unwrap() else {
        panic!("episodic evaluation")
    };
    assert_eq!(observe.episodes.data(), &[0, 1]);
    let wrong = session
        .act(&Batch::from(Array::vector(vec![0i64])))
        .unwrap_err();
    assert!(matches!(wrong, Error::InvalidArgument(_)), "{wrong}");
    let record = session
        .evaluate(|_, _| unreachable!("evaluate after begin_evaluation is out of sequence"))
        .unwrap_err();
    assert!(matches!(record, Error::OutOfSequence(_)));
    let mut step = session
        .act(&Batch::from(Array::vector(vec![0i64, 0])))
        .unwrap();
    for _ in 0..1000 {
        match step {
            Evaluation::Observe(observe) => {
                step = session
                    .act(&Batch::from(Array::vector(vec![
                        0i64;
                        observe.episodes.len()
                    ])))
                    .unwrap()
            }
            Evaluation::Result(record) => {
                assert_eq!(record.episodes, 2);
                assert_eq!(record.counts.sample, 4);
                session.close().unwrap();
                assert!(session.is_closed());
                assert!(matches!(session.ping(), Err(Error::ConnectionClosed(_))));
                return;
            }
        }
    }
    panic!("the evaluation did not end within its horizon");
}

#[test]
fn a_fatal_hello_error_is_reported_and_ends_the_session() {
    let error = Options::new()
        .access("explicit")
        .spawn(&server_command("mountain-car-v1", &[]))
        .err()
        .unwrap();
    assert!(matches!(error, Error::AccessUnavailable(_)), "{error}");
    assert!(error.is_fatal());
    let error = Options::new()
        .access("no-such-model")
        .spawn(&server_command("mountain-car-v1", &[]))
        .err()
        .unwrap();
    assert!(matches!(error, Error::AccessUnavailable(_)), "{error}");
}

#[test]
fn unsupported_addresses_are_refused_clearly() {
    for address in ["udp://127.0.0.1:9", "fd:3", "fd:x,y", "3,4"] {
        let error = rlbench::connect(address, "reset").err().unwrap();
        assert!(matches!(error, Error::Usage(_)), "{address}: {error}");
    }
}

#[test]
fn ipc_sessions_are_independent() {
    let folder = scratch("ipc");
    let address = format!("ipc://{}/server.sock", folder.display());
    let listener = Listener::start("mountain-car-v1", &["--listen", &address, "--budget", "50"]);
    let options = || {
        Options::new()
            .address(&listener.address)
            .access("reset")
            .timeout(Duration::from_secs(30))
    };
    let mut first = options().connect().unwrap();
    let mut second = options().instances(2).connect().unwrap();
    assert_ne!(first.welcome().session, second.welcome().session);
    assert_eq!(second.instances(), 2);
    first.reset(None).unwrap();
    let observations = second.reset(None).unwrap().observations;
    assert_eq!(observations.as_array().unwrap().shape(), &[2, 2]);
    first.close().unwrap();
    second.ping().unwrap();
}

/// A two-state server on tcp loopback with `folder/server/server.key_secret` and the client
/// certificates in `authorized`.
fn curve_listener(folder: &Path, authorized: &Path) -> Listener {
    let curve_secret = folder.join("server/server.key_secret");
    Listener::start(
        "kakade-two-state-v1",
        &[
            "--listen",
            "tcp://127.0.0.1:*",
            "--curve-secret",
            curve_secret.to_str().unwrap(),
            "--authorized-keys",
            authorized.to_str().unwrap(),
        ],
    )
}

#[test]
fn tcp_with_curve_admits_known_keys_and_refuses_others_at_once() {
    let folder = scratch("tcp");
    let (server_public, _) = keygen(&folder.join("server"), "server");
    let (_, client_secret) = keygen(&folder.join("clients"), "agent");
    let (_, stranger_secret) = keygen(&folder.join("strangers"), "stranger");
    let listener = curve_listener(&folder, &folder.join("clients"));
    let options = || {
        Options::new()
            .address(&listener.address)
            .access("explicit")
            .timeout(Duration::from_secs(30))
    };

    let mut admitted = options()
        .curve_keys(&server_public, &client_secret)
        .connect()
        .unwrap();
    assert_eq!(admitted.tables().unwrap().num_actions, 2);

    let began = Instant::now();
    let error = options()
        .curve_keys(&server_public, &stranger_secret)
        .connect()
        .err()
        .unwrap();
    assert!(matches!(error, Error::Unauthorized(_)), "{error}");
    assert!(error.is_fatal());
    let error = options()
        .curve_keys(&stranger_secret, &client_secret)
        .connect()
        .err()
        .unwrap();
    assert!(
        matches!(error, Error::Unauthorized(_)),
        "wrong server key: {error}"
    );
    assert!(
        began.elapsed() < Duration::from_secs(20),
        "refusals come before the deadline"
    );

    let error = options()
        .curve_keys("short", &client_secret)
        .connect()
        .err()
        .unwrap();
    assert!(matches!(error, Error::Usage(_)), "{error}");
    admitted.ping().unwrap();
}

#[test]
fn tcp_without_keys_is_unauthorized() {
    let folder = scratch("tcp-nokeys");
    let (_, _) = keygen(&folder.join("server"), "server");
    let listener = curve_listener(&folder, &folder.join("server"));
    let options = || {
        Options::new()
            .address(&listener.address)
            .access("explicit")
            .timeout(Duration::from_secs(20))
    };
    let error = options().curve_keys("", "").connect().err().unwrap();
    assert!(
        matches!(error, Error::Usage(_)),
        "empty keys are a usage error: {error}"
    );
    if std::env::var_os("RLBENCH_SERVER_KEY").is_none()
        && std::env::var_os("RLBENCH_CLIENT_KEY").is_none()
    {
        let began = Instant::now();
        let error = options().connect().err().unwrap();
        assert!(matches!(error, Error::Unauthorized(_)), "no keys: {error}");
        assert!(began.elapsed() < Duration::from_secs(10));
    }
}

#[test]
fn a_deadline_gives_up_the_connection() {
    // Nothing listens here: the request waits in the queue until the deadline.
    let folder = scratch("deadline");
    let address = format!("ipc://{}/nobody.sock", folder.display());
    let began = Instant::now();
    let error = Options::new()
        .address(address)
        .access("reset")
        .timeout(Duration::from_millis(300))
        .connect()
        .err()
        .unwrap();
    assert!(matches!(error, Error::Timeout(_)), "{error}");
    assert!(began.elapsed() < Duration::from_secs(5));
}
