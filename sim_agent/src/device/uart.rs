//! What a UART at the wrong baud rate receives: [`resample`], a pure bit-level model.
//!
//! A serial line carries 8N1 characters: a start bit (low), eight data bits least
//! significant first, a stop bit (high), the line idle (high) in between. The sender clocks
//! its bits at its own rate; the receiver waits for a falling edge, checks the start bit in
//! its middle, then samples the data bits and the stop bit in the middle of where *its*
//! bit times fall. At the same rate that reads every byte back exactly; at another rate the
//! samples fall on the wrong bits, and the receiver gets other bytes, a different number of
//! them, and framing errors (a low stop bit), whose bytes Linux delivers as they were
//! sampled (no `INPCK`, as in raw mode). Deterministic: the same bytes at the same rates
//! always give the same garbage.

/// Bits of one 8N1 character on the line.
const CHAR_BITS: usize = 10;

/// The bytes a receiver clocked at `receiver_baud` reads from `bytes`, sent back to back at
/// `sender_baud` onto an idle line (the line stays idle after them). Equal rates return
/// `bytes` unchanged; a zero rate returns nothing.
pub fn resample(bytes: &[u8], sender_baud: u32, receiver_baud: u32) -> Vec<u8> {
    if sender_baud == receiver_baud {
        return bytes.to_vec();
    }
    if sender_baud == 0 || receiver_baud == 0 {
        return Vec::new();
    }
    let mut line = Vec::with_capacity(bytes.len() * CHAR_BITS);
    for byte in bytes {
        line.push(false);
        line.extend((0..8).map(|bit| byte >> bit & 1 == 1));
        line.push(true);
    }
    // Time in units of 1 / (2 · sender · receiver) s: a sender bit lasts `2 · receiver`, a
    // receiver bit `2 · sender`, and the middle of a receiver bit falls on a whole unit.
    let sender_bit = 2 * u64::from(receiver_baud);
    let half_receiver_bit = u64::from(sender_baud);
    let level = |t: u64| line.get((t / sender_bit) as usize).copied().unwrap_or(true);
    let mut out = Vec::new();
    let mut t: u64 = 0;
    loop {
        // The next falling edge: a low bit after a high one (the line starts idle, high).
        let first = t.div_ceil(sender_bit) as usize;
        let Some(edge_bit) = (first..line.len()).find(|&i| !line[i] && (i == 0 || line[i - 1]))
        else {
            break;
        };
        let edge = edge_bit as u64 * sender_bit;
        // A start bit that is high again in its middle was a glitch: look for the next edge.
        if level(edge + half_receiver_bit) {
            t = edge + 1;
            continue;
        }
        let mut byte = 0u8;
        for bit in 0..8 {
            if level(edge + (2 * bit + 3) * half_receiver_bit) {
                byte |= 1 << bit;
            }
        }
        out.push(byte);
        // The stop bit's sample; a framing error (low) still delivers the byte.
        t = edge + 19 * half_receiver_bit;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_rates_pass_every_byte() {
        let bytes: Vec<u8> = (0..=255).collect();
        assert_eq!(resample(&bytes, 115_200, 115_200), bytes);
        // The bit-level path too, at rates close enough for the samples to stay in their bits
        // over a whole character (a 2 % mismatch is within a real UART's tolerance).
        assert_eq!(resample(&bytes, 115_200, 117_500), bytes);
    }

    #[test]
    fn wrong_rates_garble_deterministically() {
        let bytes: Vec<u8> = (0..64).map(|i| (i * 37 + 11) as u8).collect();
        for (sender, receiver) in [(115_200, 9_600), (9_600, 115_200), (115_200, 57_600)] {
            let garbled = resample(&bytes, sender, receiver);
            assert_ne!(garbled, bytes, "{sender} → {receiver}");
            assert_eq!(garbled, resample(&bytes, sender, receiver), "deterministic");
        }
        // A slow sender seen by a fast receiver: many more characters, most of them zero
        // (each low bit lasts twelve of the receiver's bits).
        let slow = resample(&bytes, 9_600, 115_200);
        assert!(slow.len() > bytes.len(), "{}", slow.len());
        // A fast sender seen by a slow receiver: a character swallows several of the sender's.
        assert!(resample(&bytes, 115_200, 9_600).len() < bytes.len() / 4);
    }

    #[test]
    fn an_idle_line_or_no_clock_gives_nothing() {
        assert!(resample(&[], 9_600, 115_200).is_empty());
        // Only the start bits of 0xFF are low: to a receiver twelve times faster, each one
        // is a whole character of zeros (a framing error, delivered as sampled).
        assert_eq!(resample(&[0xFF; 8], 9_600, 115_200), [0; 8]);
        assert!(resample(&[1, 2, 3], 0, 9_600).is_empty());
    }
}
