//! Forward error correction: a systematic Reed-Solomon code over GF(2^8) (field
//! polynomial x^8 + x^4 + x^3 + x^2 + 1, `0x11d`; generator roots alpha^0 ..
//! alpha^(PARITY-1), alpha = 2), shortened to blocks of up to [`MAX_BLOCK`] symbols, of
//! which [`PARITY`] are parity. Decoding: syndromes, Berlekamp-Massey for the error
//! locator, Chien search for its roots and Forney's formula for the error values;
//! up to [`CORRECTABLE`] wrong symbols per block are corrected, more are reported
//! (or, rarely, miscorrected: the datagram's CRC-32 is the final check).
//!
//! Table-based, no allocation, constant-size buffers, no panics.

/// Wrong symbols a block corrects. At 1 % corrupted bytes (issue 10's faults) a full
/// block of 255 bytes has more than 6 wrong in 1.5 % of the frames (Poisson with
/// mean 2.55, as measured on the simulator's channel), a block of a 512-byte
/// chunk's frame (three of about 190 bytes) in 0.35 %: well below the 20 % of
/// frames dropped, for 14 bytes of parity a block; 5 would lose 1.3 % of such
/// blocks, 7 save 0.3 % for 2 bytes more (docs/device-link.md).
pub const CORRECTABLE: usize = 6;
/// Parity symbols per block.
pub const PARITY: usize = 2 * CORRECTABLE;
/// Symbols per block at most (data and parity): the field's 255 nonzero elements.
pub const MAX_BLOCK: usize = 255;
/// Data symbols per block at most.
pub const MAX_DATA: usize = MAX_BLOCK - PARITY;

/// Why a block was not decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FecError {
    /// More data symbols than a block holds.
    TooLong {
        /// Data symbols given.
        len: usize,
        /// [`MAX_DATA`].
        limit: usize,
    },
    /// More wrong symbols than [`CORRECTABLE`] (the errors are detected, not located).
    Uncorrectable,
}

impl core::fmt::Display for FecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FecError::TooLong { len, limit } => {
                write!(
                    f,
                    "a Reed-Solomon block of {len} data bytes (at most {limit})"
                )
            }
            FecError::Uncorrectable => write!(
                f,
                "more than {CORRECTABLE} wrong bytes in a Reed-Solomon block"
            ),
        }
    }
}

/// alpha^i for i in 0..510 (twice round, so that a product needs no reduction) and
/// the discrete logarithm of every nonzero element (`LOG[0]` unused).
struct Tables {
    exp: [u8; 510],
    log: [u8; 256],
}

// Evaluated at compile time only: an index out of range would be a build error.
#[allow(clippy::indexing_slicing)]
const fn tables() -> Tables {
    let mut exp = [0u8; 510];
    let mut log = [0u8; 256];
    let mut x: u16 = 1;
    let mut i = 0;
    while i < 255 {
        exp[i] = x as u8;
        exp[i + 255] = x as u8;
        log[x as usize] = i as u8;
        x <<= 1;
        if x & 0x100 != 0 {
            x ^= 0x11d;
        }
        i += 1;
    }
    Tables { exp, log }
}

const TABLES: Tables = tables();

/// alpha^i (any i).
fn alpha_pow(i: usize) -> u8 {
    TABLES.exp.get(i % 255).copied().unwrap_or(0)
}

fn log(a: u8) -> usize {
    usize::from(TABLES.log.get(usize::from(a)).copied().unwrap_or(0))
}

fn mul(a: u8, b: u8) -> u8 {
    if a == 0 || b == 0 {
        return 0;
    }
    TABLES.exp.get(log(a) + log(b)).copied().unwrap_or(0)
}

/// a / b (0 for b = 0: callers check).
fn div(a: u8, b: u8) -> u8 {
    if a == 0 || b == 0 {
        return 0;
    }
    TABLES.exp.get(log(a) + 255 - log(b)).copied().unwrap_or(0)
}

/// The generator polynomial prod (x - alpha^j), j < PARITY, highest degree first
/// (monic: `[0]` is 1).
// Evaluated at compile time only: an index out of range would be a build error.
#[allow(clippy::indexing_slicing)]
const fn generator() -> [u8; PARITY + 1] {
    const fn mul_const(a: u8, b: u8) -> u8 {
        if a == 0 || b == 0 {
            return 0;
        }
        TABLES.exp[TABLES.log[a as usize] as usize + TABLES.log[b as usize] as usize]
    }
    // Lowest degree first while multiplying, reversed at the end.
    let mut g = [0u8; PARITY + 1];
    g[0] = 1;
    let mut j = 0;
    while j < PARITY {
        let root = TABLES.exp[j];
        // g(x) * (x + root)
        let mut i = j + 1;
        while i > 0 {
            g[i] = g[i - 1] ^ mul_const(g[i], root);
            i -= 1;
        }
        g[0] = mul_const(g[0], root);
        j += 1;
    }
    let mut out = [0u8; PARITY + 1];
    let mut k = 0;
    while k <= PARITY {
        out[k] = g[PARITY - k];
        k += 1;
    }
    out
}

const GENERATOR: [u8; PARITY + 1] = generator();

/// The parity symbols of `data` (at most [`MAX_DATA`] bytes): the codeword is
/// `data` followed by them.
pub fn parity(data: &[u8]) -> Result<[u8; PARITY], FecError> {
    if data.len() > MAX_DATA {
        return Err(FecError::TooLong {
            len: data.len(),
            limit: MAX_DATA,
        });
    }
    // The remainder of data(x) * x^PARITY divided by the generator, by the usual
    // shift register.
    let mut rem = [0u8; PARITY];
    for &d in data {
        let feedback = d ^ rem.first().copied().unwrap_or(0);
        rem.rotate_left(1);
        if let Some(last) = rem.last_mut() {
            *last = 0;
        }
        if feedback != 0 {
            for (r, &g) in rem.iter_mut().zip(GENERATOR.iter().skip(1)) {
                *r ^= mul(feedback, g);
            }
        }
    }
    Ok(rem)
}

/// Corrects the codeword `data` + `parity` in place (`data` at most [`MAX_DATA`]
/// bytes); returns how many symbols were wrong. On an error nothing is changed.
pub fn correct(data: &mut [u8], parity: &mut [u8; PARITY]) -> Result<usize, FecError> {
    if data.len() > MAX_DATA {
        return Err(FecError::TooLong {
            len: data.len(),
            limit: MAX_DATA,
        });
    }
    let n = data.len() + PARITY;
    let syndromes = syndromes_of(data, parity);
    if syndromes.iter().all(|&s| s == 0) {
        return Ok(0);
    }
    let locator = berlekamp_massey(&syndromes)?;
    let degree = locator.iter().rposition(|&c| c != 0).unwrap_or(0);
    // Chien search: symbol k (degree n-1-k) is wrong where the locator vanishes at
    // alpha^-(n-1-k).
    let mut positions = [0usize; CORRECTABLE];
    let mut found = 0;
    for k in 0..n {
        let inverse = 255 - (n - 1 - k) % 255;
        if evaluate(&locator, inverse) == 0 {
            let slot = positions.get_mut(found).ok_or(FecError::Uncorrectable)?;
            *slot = k;
            found += 1;
        }
    }
    if found != degree {
        return Err(FecError::Uncorrectable);
    }
    // Error evaluator Omega = S * Lambda mod x^PARITY (lowest degree first).
    let mut omega = [0u8; PARITY];
    for (i, o) in omega.iter_mut().enumerate() {
        *o = (0..=i).fold(0, |acc, k| {
            let lambda = locator.get(k).copied().unwrap_or(0);
            let s = syndromes.get(i - k).copied().unwrap_or(0);
            acc ^ mul(lambda, s)
        });
    }
    // Forney (first root alpha^0): e = X * Omega(X^-1) / Lambda'(X^-1).
    let mut values = [0u8; CORRECTABLE];
    for (&k, value) in positions.iter().zip(values.iter_mut()).take(found) {
        let power = (n - 1 - k) % 255;
        let inverse = 255 - power;
        let numerator = evaluate(&omega, inverse);
        // The formal derivative keeps the odd terms: sum Lambda_i x^(i-1), i odd.
        let denominator = locator
            .iter()
            .enumerate()
            .skip(1)
            .step_by(2)
            .fold(0, |acc, (i, &c)| acc ^ mul(c, alpha_pow(inverse * (i - 1))));
        if denominator == 0 {
            return Err(FecError::Uncorrectable);
        }
        *value = mul(alpha_pow(power), div(numerator, denominator));
        if *value == 0 {
            return Err(FecError::Uncorrectable);
        }
    }
    apply(data, parity, &positions, &values, found);
    // Beyond CORRECTABLE errors a locator may still split; what it leads to must be
    // a codeword, or the block is left as it came.
    if syndromes_of(data, parity).iter().any(|&s| s != 0) {
        apply(data, parity, &positions, &values, found);
        return Err(FecError::Uncorrectable);
    }
    Ok(found)
}

/// Adds `values` to the symbols at `positions` (the first `found`).
fn apply(
    data: &mut [u8],
    parity: &mut [u8; PARITY],
    positions: &[usize; CORRECTABLE],
    values: &[u8; CORRECTABLE],
    found: usize,
) {
    let len = data.len();
    for (&k, &value) in positions.iter().zip(values.iter()).take(found) {
        let symbol = match k.checked_sub(len) {
            None => data.get_mut(k),
            Some(p) => parity.get_mut(p),
        };
        if let Some(symbol) = symbol {
            *symbol ^= value;
        }
    }
}

/// The syndromes S_j = r(alpha^j) of the codeword, Horner over the symbols, highest
/// degree first.
fn syndromes_of(data: &[u8], parity: &[u8; PARITY]) -> [u8; PARITY] {
    let mut syndromes = [0u8; PARITY];
    for (j, s) in syndromes.iter_mut().enumerate() {
        *s = data
            .iter()
            .chain(parity.iter())
            .fold(0, |acc, &c| times_alpha_pow(acc, j) ^ c);
    }
    syndromes
}

/// a * alpha^j for j < 255: one lookup each way (the syndromes' inner loop, every
/// received byte twelve times).
fn times_alpha_pow(a: u8, j: usize) -> u8 {
    if a == 0 {
        return 0;
    }
    TABLES.exp.get(log(a) + j).copied().unwrap_or(0)
}

/// The polynomial `poly` (lowest degree first) at alpha^power.
fn evaluate(poly: &[u8], power: usize) -> u8 {
    poly.iter()
        .enumerate()
        .filter(|(_, &c)| c != 0)
        .fold(0, |acc, (i, &c)| acc ^ mul(c, alpha_pow(power * i)))
}

/// The error locator Lambda (lowest degree first, Lambda_0 = 1) of `syndromes`, or
/// [`FecError::Uncorrectable`] when it locates more than [`CORRECTABLE`] errors.
fn berlekamp_massey(syndromes: &[u8; PARITY]) -> Result<[u8; PARITY + 1], FecError> {
    let mut current = [0u8; PARITY + 1];
    let mut previous = [0u8; PARITY + 1];
    if let (Some(c), Some(p)) = (current.first_mut(), previous.first_mut()) {
        *c = 1;
        *p = 1;
    }
    let mut length = 0usize;
    let mut shift = 1usize;
    let mut last_discrepancy = 1u8;
    for (n, &s) in syndromes.iter().enumerate() {
        let discrepancy = (1..=length).fold(s, |acc, i| {
            let c = current.get(i).copied().unwrap_or(0);
            let earlier = n.checked_sub(i).and_then(|k| syndromes.get(k)).copied();
            acc ^ mul(c, earlier.unwrap_or(0))
        });
        if discrepancy == 0 {
            shift += 1;
            continue;
        }
        let factor = div(discrepancy, last_discrepancy);
        let before = current;
        for (i, &p) in previous.iter().enumerate() {
            if let Some(c) = current.get_mut(i + shift) {
                *c ^= mul(factor, p);
            }
        }
        if 2 * length <= n {
            length = n + 1 - length;
            previous = before;
            last_discrepancy = discrepancy;
            shift = 1;
        } else {
            shift += 1;
        }
    }
    if length > CORRECTABLE {
        return Err(FecError::Uncorrectable);
    }
    Ok(current)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use proptest::prelude::*;

    use super::*;

    #[test]
    fn the_tables_are_the_field() {
        // alpha has order 255; every nonzero element has a logarithm and an inverse.
        assert_eq!(alpha_pow(255), 1);
        for a in 1..=255u8 {
            assert_eq!(alpha_pow(log(a)), a);
            assert_eq!(mul(a, div(1, a)), 1, "{a}");
        }
        // The generator vanishes at each of its roots.
        for j in 0..PARITY {
            let at = GENERATOR
                .iter()
                .fold(0, |acc, &g| mul(acc, alpha_pow(j)) ^ g);
            assert_eq!(at, 0, "root {j}");
        }
    }

    /// Data, the symbols to corrupt (position modulo the codeword, nonzero error).
    fn block_and_errors(most: usize) -> impl Strategy<Value = (Vec<u8>, Vec<(usize, u8)>)> {
        (
            proptest::collection::vec(any::<u8>(), 1..=MAX_DATA),
            proptest::collection::vec((any::<usize>(), 1..=255u8), 0..=most),
        )
    }

    /// `data` and its parity with each `(at, e)` XORed into symbol `at` (modulo the
    /// block's length) of the two.
    fn with_errors(data: &[u8], errors: &[(usize, u8)]) -> (Vec<u8>, [u8; PARITY]) {
        let mut parity_bytes = parity(data).unwrap();
        let n = data.len() + PARITY;
        let mut received = data.to_vec();
        for &(at, e) in errors {
            let k = at % n;
            if k < data.len() {
                received[k] ^= e;
            } else {
                parity_bytes[k - data.len()] ^= e;
            }
        }
        (received, parity_bytes)
    }

    proptest! {
        /// Any <= CORRECTABLE wrong symbols, anywhere in data or parity, are corrected.
        #[test]
        fn up_to_t_symbol_errors_are_corrected((data, errors) in block_and_errors(CORRECTABLE)) {
            let (mut received, mut parity_bytes) = with_errors(&data, &errors);
            let n = data.len() + PARITY;
            // Two errors on one symbol may cancel: count the symbols that differ.
            let expected_parity = parity(&data).unwrap();
            let distinct = (0..n).filter(|&k| if k < data.len() { received[k] != data[k] } else { parity_bytes[k - data.len()] != expected_parity[k - data.len()] }).count();
            prop_assert_eq!(correct(&mut received, &mut parity_bytes), Ok(distinct));
            prop_assert_eq!(&received, &data);
            prop_assert_eq!(parity_bytes, expected_parity);
        }

        /// More wrong symbols are either reported (nothing changed) or "corrected"
        /// to another codeword: never a panic; the CRC above catches the second.
        #[test]
        fn more_errors_never_panic((data, errors) in block_and_errors(40)) {
            let (mut received, mut parity_bytes) = with_errors(&data, &errors);
            let before = (received.clone(), parity_bytes);
            match correct(&mut received, &mut parity_bytes) {
                Ok(_) => prop_assert_eq!(parity(&received).unwrap(), parity_bytes),
                Err(e) => {
                    prop_assert_eq!(e, FecError::Uncorrectable);
                    prop_assert_eq!((received, parity_bytes), before);
                }
            }
        }

        /// Random bytes as data and parity never panic.
        #[test]
        fn random_blocks_never_panic(mut data in proptest::collection::vec(any::<u8>(), 0..300), mut p in any::<[u8; PARITY]>()) {
            let _ = correct(&mut data, &mut p);
        }
    }

    #[test]
    fn too_long_is_refused() {
        let data = [7u8; MAX_DATA + 1];
        let limit = MAX_DATA;
        assert_eq!(
            parity(&data),
            Err(FecError::TooLong {
                len: limit + 1,
                limit
            })
        );
    }
}
