//! Keeps `docs/serial-link.md` true: every test vector in it is parsed back from the
//! document and checked against the crate. A vector that is wrong, missing or extra fails.
//!
//! Convention of the document ("Test vectors"): a fenced block whose first line is
//! `vector: NAME`, then `key: value` lines: `message` (the type), its fields, `payload`,
//! `crc`, `crc_bytes` and `frame` (hex bytes separated by spaces). The corrupted vector has
//! `message: corrupt`, `based_on`, `flipped_index`, `flipped`, `frame` and `error: Crc`.

use std::collections::BTreeMap;

use xdrive_link::codec::{self, CRC};
use xdrive_link::{
    DeviceHello, DeviceMessage, FrameDecoder, FrameError, HostHello, HostMessage, MAX_FRAME_LEN,
    Name, Powers, Sample,
};

const DOC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/serial-link.md");

/// The vectors the document must have, in its order.
const EXPECTED: [&str; 7] = [
    "host-hello",
    "powers",
    "device-hello-accepted",
    "device-hello-refused",
    "sample-armed",
    "sample-tripped",
    "corrupt-powers",
];

#[derive(Debug)]
struct Vector {
    name: String,
    fields: BTreeMap<String, String>,
}

impl Vector {
    fn get(&self, key: &str) -> &str {
        self.fields.get(key).unwrap_or_else(|| panic!("vector {}: no `{key}` line", self.name))
    }

    fn int<T: TryFrom<i64>>(&self, key: &str) -> T {
        let text = self.get(key).split_whitespace().next().unwrap_or("");
        let value = match text.strip_prefix("0x") {
            Some(hex) => i64::from_str_radix(hex, 16),
            None => text.parse(),
        }
        .unwrap_or_else(|_| panic!("vector {}: `{key}` is not an integer: {text:?}", self.name));
        T::try_from(value)
            .unwrap_or_else(|_| panic!("vector {}: `{key}` = {value} is out of range", self.name))
    }

    fn array<T: TryFrom<i64>>(&self, key: &str) -> [T; 4] {
        let text = self.get(key);
        let inner = text
            .strip_prefix('[')
            .and_then(|t| t.strip_suffix(']'))
            .unwrap_or_else(|| panic!("vector {}: `{key}` is not [a, b, c, d]", self.name));
        let values: Vec<T> = inner
            .split(',')
            .map(|v| {
                let v: i64 = v.trim().parse().unwrap_or_else(|_| {
                    panic!("vector {}: `{key}` has a non-integer {v:?}", self.name)
                });
                T::try_from(v).unwrap_or_else(|_| panic!("vector {}: {v} out of range", self.name))
            })
            .collect();
        values
            .try_into()
            .unwrap_or_else(|_| panic!("vector {}: `{key}` needs four values", self.name))
    }

    fn name_field(&self, key: &str) -> Name {
        let text = self.get(key);
        let inner = text
            .strip_prefix('"')
            .and_then(|t| t.strip_suffix('"'))
            .unwrap_or_else(|| panic!("vector {}: `{key}` is not quoted", self.name));
        assert!(inner.len() <= 16, "vector {}: `{key}` longer than 16 bytes", self.name);
        Name::new(inner)
    }

    fn hex(&self, key: &str) -> Vec<u8> {
        self.get(key)
            .split_whitespace()
            .map(|b| {
                assert_eq!(
                    b.len(),
                    2,
                    "vector {}: `{key}` byte {b:?} is not two hex digits",
                    self.name
                );
                u8::from_str_radix(b, 16).unwrap_or_else(|_| {
                    panic!("vector {}: `{key}` byte {b:?} is not hex", self.name)
                })
            })
            .collect()
    }

    /// Fails on a key the checks below would not read, so that a typo cannot hide a field.
    fn only(&self, fields: &[&str]) {
        let framing = ["vector", "message", "payload", "crc", "crc_bytes", "frame"];
        for key in self.fields.keys() {
            assert!(
                fields.contains(&key.as_str()) || framing.contains(&key.as_str()),
                "vector {}: unknown key `{key}`",
                self.name
            );
        }
        for key in fields {
            self.get(key);
        }
    }
}

fn vectors(doc: &str) -> Vec<Vector> {
    let mut vectors = Vec::new();
    let mut lines = doc.lines();
    while let Some(line) = lines.next() {
        if !line.trim_start().starts_with("```") {
            continue;
        }
        let block: Vec<&str> =
            lines.by_ref().take_while(|l| !l.trim_start().starts_with("```")).collect();
        let Some(first) = block.first() else { continue };
        let Some(name) = first.strip_prefix("vector:") else { continue };
        let mut fields = BTreeMap::new();
        for line in &block {
            let (key, value) = line
                .split_once(':')
                .unwrap_or_else(|| panic!("vector {name}: line {line:?} has no `:`"));
            let previous = fields.insert(key.trim().to_owned(), value.trim().to_owned());
            assert!(previous.is_none(), "vector {name}: `{key}` twice");
        }
        vectors.push(Vector { name: name.trim().to_owned(), fields });
    }
    vectors
}

enum Message {
    Host(HostMessage),
    Device(DeviceMessage),
}

fn message(v: &Vector) -> Message {
    match v.get("message") {
        "HostHello" => {
            v.only(&["protocol_version", "host_name", "wheel_count", "counts_per_rev"]);
            Message::Host(HostMessage::Hello(HostHello {
                protocol_version: v.int("protocol_version"),
                host_name: v.name_field("host_name"),
                wheel_count: v.int("wheel_count"),
                counts_per_rev: v.int("counts_per_rev"),
            }))
        }
        "Powers" => {
            v.only(&["seq", "powers"]);
            Message::Host(HostMessage::Powers(Powers {
                seq: v.int("seq"),
                powers: v.array("powers"),
            }))
        }
        "DeviceHello" => {
            v.only(&[
                "protocol_version",
                "firmware_name",
                "wheel_count",
                "counts_per_rev",
                "power_max",
                "sample_period_us",
                "capabilities",
                "boot_id",
                "result",
            ]);
            Message::Device(DeviceMessage::Hello(DeviceHello {
                protocol_version: v.int("protocol_version"),
                firmware_name: v.name_field("firmware_name"),
                wheel_count: v.int("wheel_count"),
                counts_per_rev: v.int("counts_per_rev"),
                power_max: v.int("power_max"),
                sample_period_us: v.int("sample_period_us"),
                capabilities: v.int("capabilities"),
                boot_id: v.int("boot_id"),
                result: v.int("result"),
            }))
        }
        "Sample" => {
            v.only(&[
                "time_us",
                "counts",
                "applied_seq",
                "state",
                "fault_code",
                "supply_mv",
                "bad_frames",
                "watchdog_trips",
            ]);
            Message::Device(DeviceMessage::Sample(Sample {
                time_us: v.int("time_us"),
                counts: v.array("counts"),
                applied_seq: v.int("applied_seq"),
                state: v.int("state"),
                fault_code: v.int("fault_code"),
                supply_mv: v.int("supply_mv"),
                bad_frames: v.int("bad_frames"),
                watchdog_trips: v.int("watchdog_trips"),
            }))
        }
        other => panic!("vector {}: unknown message type {other:?}", v.name),
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ")
}

/// Checks one message vector; returns its frame.
fn check_message(v: &Vector) -> Vec<u8> {
    let mut out = [0; MAX_FRAME_LEN];
    let message = message(v);
    let (frame, length) = match &message {
        Message::Host(m) => {
            let length = match m {
                HostMessage::Hello(_) => 24,
                HostMessage::Powers(_) => 13,
            };
            (codec::encode(m, &mut out).expect("fits"), length)
        }
        Message::Device(m) => {
            let length = match m {
                DeviceMessage::Hello(_) => 39,
                DeviceMessage::Sample(_) => 34,
            };
            (codec::encode(m, &mut out).expect("fits"), length)
        }
    };
    let frame = frame.to_vec();

    // The payload, CRC and frame the document states are the crate's.
    let payload = v.hex("payload");
    assert_eq!(payload.len(), length, "vector {}: payload length", v.name);
    let crc: u32 = v.int("crc");
    assert_eq!(CRC.checksum(&payload), crc, "vector {}: crc is not the CRC-32 of payload", v.name);
    assert_eq!(v.hex("crc_bytes"), crc.to_le_bytes(), "vector {}: crc_bytes", v.name);
    assert_eq!(
        hex(&frame),
        hex(&v.hex("frame")),
        "vector {}: the crate encodes the stated message to another frame (left)",
        v.name
    );
    assert_eq!(frame.len(), length + 4 + 1 + 1, "vector {}: frame length", v.name);
    let mut unstuffed = frame[..frame.len() - 1].to_vec();
    let len = cobs::decode_in_place(&mut unstuffed).expect("valid COBS");
    assert_eq!(&unstuffed[..len - 4], payload.as_slice(), "vector {}: payload", v.name);
    assert_eq!(&unstuffed[len - 4..len], crc.to_le_bytes(), "vector {}: trailing CRC", v.name);

    // Decoding the frame gives the message back, with `decode` and through a stream.
    let mut body = v.hex("frame");
    assert_eq!(body.pop(), Some(0), "vector {}: the frame ends with its sentinel", v.name);
    assert!(!body.contains(&0), "vector {}: a zero inside the frame", v.name);
    match &message {
        Message::Host(m) => {
            assert_eq!(codec::decode::<HostMessage>(&mut body.clone()).as_ref(), Ok(m));
            let mut decoder = FrameDecoder::new();
            let got: Vec<_> =
                frame.iter().filter_map(|b| decoder.push::<HostMessage>(*b)).collect();
            assert_eq!(got, [Ok(*m)], "vector {}", v.name);
        }
        Message::Device(m) => {
            assert_eq!(codec::decode::<DeviceMessage>(&mut body.clone()).as_ref(), Ok(m));
            let mut decoder = FrameDecoder::new();
            let got: Vec<_> =
                frame.iter().filter_map(|b| decoder.push::<DeviceMessage>(*b)).collect();
            assert_eq!(got, [Ok(*m)], "vector {}", v.name);
        }
    }
    frame
}

fn check_corrupt(v: &Vector, frames: &BTreeMap<String, Vec<u8>>) {
    for key in v.fields.keys() {
        assert!(
            ["vector", "message", "based_on", "flipped_index", "flipped", "frame", "error"]
                .contains(&key.as_str()),
            "vector {}: unknown key `{key}`",
            v.name
        );
    }
    assert_eq!(v.get("error"), "Crc", "vector {}", v.name);
    let original = frames
        .get(v.get("based_on"))
        .unwrap_or_else(|| panic!("vector {}: based_on names no vector before it", v.name));
    let frame = v.hex("frame");
    let index: usize = v.int("flipped_index");
    assert_eq!(frame.len(), original.len(), "vector {}: length", v.name);
    let differing: Vec<usize> = (0..frame.len()).filter(|&i| frame[i] != original[i]).collect();
    assert_eq!(differing, [index], "vector {}: exactly the flipped byte differs", v.name);
    let (from, to) = v.get("flipped").split_once("->").expect("flipped: 0xAA -> 0xBB");
    let byte = |t: &str| u8::from_str_radix(t.trim().trim_start_matches("0x"), 16).expect("hex");
    assert_eq!((byte(from), byte(to)), (original[index], frame[index]), "vector {}", v.name);
    assert_eq!((original[index] ^ frame[index]).count_ones(), 1, "vector {}: one bit", v.name);

    let mut body = frame[..frame.len() - 1].to_vec();
    assert_eq!(codec::decode::<HostMessage>(&mut body), Err(FrameError::Crc), "vector {}", v.name);
    let mut body = frame[..frame.len() - 1].to_vec();
    assert_eq!(
        codec::decode::<DeviceMessage>(&mut body),
        Err(FrameError::Crc),
        "vector {}",
        v.name
    );
    let mut decoder = FrameDecoder::new();
    let got: Vec<_> = frame.iter().filter_map(|b| decoder.push::<HostMessage>(*b)).collect();
    assert_eq!(got, [Err(FrameError::Crc)], "vector {}", v.name);
}

#[test]
fn every_vector_of_the_document_matches_the_crate() {
    let doc = std::fs::read_to_string(DOC).unwrap_or_else(|e| panic!("reading {DOC}: {e}"));
    let vectors = vectors(&doc);
    let names: Vec<&str> = vectors.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, EXPECTED, "the document's vectors");
    let mut frames = BTreeMap::new();
    for v in &vectors {
        if v.get("message") == "corrupt" {
            check_corrupt(v, &frames);
        } else {
            frames.insert(v.name.clone(), check_message(v));
        }
    }
    assert_eq!(frames.len(), EXPECTED.len() - 1);
}

#[test]
fn the_documented_crc_parameters_are_the_crate_s() {
    let doc = std::fs::read_to_string(DOC).unwrap_or_else(|e| panic!("reading {DOC}: {e}"));
    assert_eq!(CRC.checksum(b"123456789"), 0xCBF4_3926);
    for text in ["`0x04C11DB7`", "`0xEDB88320`", "`0xFFFFFFFF`", "`0xCBF43926`", "**64 bytes**"] {
        assert!(doc.contains(text), "the document names {text}");
    }
    assert_eq!(MAX_FRAME_LEN, 64);
    assert!(doc.contains(&format!("Protocol version: **{}**", xdrive_link::PROTOCOL_VERSION)));
}

#[test]
fn the_worked_cobs_example_is_the_powers_vector() {
    let doc = std::fs::read_to_string(DOC).unwrap_or_else(|e| panic!("reading {DOC}: {e}"));
    let powers = vectors(&doc).into_iter().find(|v| v.name == "powers").expect("powers vector");
    let frame = hex(&powers.hex("frame"));
    // The worked example writes the frame with ` · ` between its groups.
    let worked = doc
        .lines()
        .skip_while(|l| !l.starts_with("Worked example"))
        .take(4)
        .collect::<Vec<_>>()
        .join(" ");
    let start = worked.find("`04 01").expect("the worked example's frame");
    let end = worked[start + 1..].find('`').expect("closing backtick") + start + 1;
    let example = worked[start + 1..end].replace(" · ", " ");
    assert_eq!(example, frame);
    let payload = hex(&powers.hex("payload"));
    let crc = hex(&powers.hex("crc_bytes"));
    assert!(worked.contains(&format!("`{payload} {crc}`")), "the worked example's payload");
}

const PORTING: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/porting.md");

/// The C compiler of the host, if any.
fn c_compiler() -> Option<&'static str> {
    ["cc", "gcc", "clang"].into_iter().find(|cc| {
        std::process::Command::new(cc).arg("--version").output().is_ok_and(|o| o.status.success())
    })
}

/// `value` of a vector field as a C `long long` literal.
fn c_int(v: &Vector, key: &str) -> String {
    format!("{}LL", v.int::<i64>(key))
}

/// C statements checking the struct `m` of vector `v` field by field.
fn c_field_checks(v: &Vector) -> (&'static str, Vec<String>) {
    let ints = |keys: &[&str]| -> Vec<String> {
        keys.iter().map(|k| format!("(long long)m.{k} == {}", c_int(v, k))).collect()
    };
    let array = |key: &str, member: &str| -> Vec<String> {
        v.array::<i64>(key)
            .iter()
            .enumerate()
            .map(|(i, value)| format!("(long long)m.{member}[{i}] == {value}LL"))
            .collect()
    };
    let name = |key: &str| -> String {
        format!("strncmp(m.{key}, \"{}\", 16) == 0", v.name_field(key).as_str())
    };
    match v.get("message") {
        "HostHello" => {
            let mut checks = ints(&["protocol_version", "wheel_count", "counts_per_rev"]);
            checks.push(name("host_name"));
            ("host_hello", checks)
        }
        "Powers" => {
            let mut checks = ints(&["seq"]);
            checks.extend(array("powers", "power"));
            ("powers", checks)
        }
        "DeviceHello" => {
            let mut checks = ints(&[
                "protocol_version",
                "wheel_count",
                "counts_per_rev",
                "power_max",
                "sample_period_us",
                "capabilities",
                "boot_id",
                "result",
            ]);
            checks.push(name("firmware_name"));
            ("device_hello", checks)
        }
        "Sample" => {
            let mut checks = ints(&[
                "time_us",
                "applied_seq",
                "state",
                "fault_code",
                "supply_mv",
                "bad_frames",
                "watchdog_trips",
            ]);
            checks.extend(array("counts", "counts"));
            ("sample", checks)
        }
        other => panic!("no C struct for {other}"),
    }
}

fn c_bytes(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("0x{b:02x}")).collect::<Vec<_>>().join(", ")
}

#[test]
fn the_porting_guide_s_c_code_matches_the_vectors() {
    let Some(cc) = c_compiler() else {
        eprintln!(
            "NOTICE: no C compiler (cc, gcc, clang) on PATH: skipping the porting guide's C check"
        );
        return;
    };
    let guide =
        std::fs::read_to_string(PORTING).unwrap_or_else(|e| panic!("reading {PORTING}: {e}"));
    let mut c_code = String::new();
    let mut lines = guide.lines();
    while let Some(line) = lines.next() {
        if line.trim() == "```c" {
            for line in lines.by_ref().take_while(|l| !l.trim_start().starts_with("```")) {
                c_code.push_str(line);
                c_code.push('\n');
            }
        }
    }
    assert!(c_code.contains("link_encode") && c_code.contains("link_decode"), "the guide's C");

    let doc = std::fs::read_to_string(DOC).unwrap_or_else(|e| panic!("reading {DOC}: {e}"));
    let mut harness =
        String::from("#include <stdio.h>\n#include <string.h>\n#include <stdlib.h>\n");
    harness.push_str(&c_code);
    harness.push_str(
        "static int failures;\n\
         #define CHECK(cond, what) do { if (!(cond)) { printf(\"FAILED: %s\\n\", what); failures++; } } while (0)\n\
         int main(void) {\n\
         CHECK(link_crc32((const uint8_t *)\"123456789\", 9) == 0xCBF43926u, \"crc check value\");\n",
    );
    let mut frames = BTreeMap::new();
    let mut checked = 0;
    for v in vectors(&doc) {
        let name = &v.name;
        if v.get("message") == "corrupt" {
            let frame = v.hex("frame");
            harness.push_str(&format!(
                "{{ uint8_t f[] = {{ {} }}; CHECK(link_decode(f, sizeof f - 1) == 0, \"{name}: dropped\"); }}\n",
                c_bytes(&frame)
            ));
            checked += 1;
            continue;
        }
        let (payload, frame) = (v.hex("payload"), v.hex("frame"));
        let (strukt, checks) = c_field_checks(&v);
        harness.push_str(&format!(
            "{{\n static const uint8_t payload[] = {{ {p} }};\n static const uint8_t frame[] = {{ {f} }};\n\
             uint8_t out[64]; size_t n = link_encode(payload, sizeof payload, out);\n\
             CHECK(n == sizeof frame && memcmp(out, frame, n) == 0, \"{name}: encode\");\n\
             uint8_t f[64]; memcpy(f, frame, sizeof frame - 1);\n\
             CHECK(link_decode(f, sizeof frame - 1) == sizeof payload && memcmp(f, payload, sizeof payload) == 0, \"{name}: decode\");\n\
             struct {strukt} m; CHECK(sizeof m == sizeof payload, \"{name}: struct size\");\n\
             memcpy(&m, payload, sizeof m);\n",
            p = c_bytes(&payload),
            f = c_bytes(&frame),
        ));
        for check in checks {
            let what = check.replace('"', "'");
            harness.push_str(&format!(" CHECK({check}, \"{name}: {what}\");\n"));
        }
        harness.push_str("}\n");
        frames.insert(name.clone(), frame);
        checked += 1;
    }
    assert_eq!(checked, EXPECTED.len());
    harness.push_str(&format!(
        "if (failures) {{\n return 1;\n}}\nprintf(\"ok {checked}\\n\");\nreturn 0;\n}}\n"
    ));

    let dir = std::env::temp_dir().join(format!("xdrive-link-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let (source, binary) = (dir.join("guide.c"), dir.join("guide"));
    std::fs::write(&source, &harness).expect("write the C harness");
    let compiled = std::process::Command::new(cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-o"])
        .arg(&binary)
        .arg(&source)
        .output()
        .expect("run the C compiler");
    assert!(
        compiled.status.success(),
        "the porting guide's C does not compile ({}):\n{}",
        source.display(),
        String::from_utf8_lossy(&compiled.stderr)
    );
    let run = std::process::Command::new(&binary).output().expect("run the C harness");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "the porting guide's C fails the vectors:\n{stdout}");
    assert_eq!(stdout.trim(), format!("ok {checked}"));
    let _ = std::fs::remove_dir_all(&dir);
}
