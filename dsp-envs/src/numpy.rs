//! The random number generators of the reference environments, bit for bit.
//!
//! gym 0.15.4 seeds `numpy.random.RandomState` (MT19937) from a SHA-512 hash of the seed;
//! Gymnasium 1.x seeds `numpy.random.Generator(PCG64(SeedSequence(seed)))`. Environments draw
//! from them in the reference's call order, so a seed here gives the reference's episode.
//! What each step computes is described in `docs/seeding.md`; the tests below hold test vectors
//! from the real numpy (its section 4).

use sha2::{Digest, Sha512};

/// The random draws an environment makes, as numpy's two generator APIs provide them.
// One per environment, made at reset: the size difference costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum EnvRng {
    /// gym 0.15.4: `RandomState` with gym's hashed seed.
    Legacy(RandomState),
    /// Gymnasium 1.x: `Generator(PCG64(SeedSequence(seed)))`.
    Generator(Generator),
}

impl EnvRng {
    /// gym 0.15.4's `env.seed(seed)`.
    pub fn gym(seed: u64) -> EnvRng {
        EnvRng::Legacy(RandomState::gym_seeded(seed))
    }

    /// Gymnasium's `env.reset(seed=seed)`.
    pub fn gymnasium(seed: u64) -> EnvRng {
        EnvRng::Generator(Generator::seeded(seed))
    }

    /// `uniform(low, high)`: `low + (high - low) * u`, with `u` a 53-bit double in [0, 1).
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        let u = match self {
            EnvRng::Legacy(r) => r.random(),
            EnvRng::Generator(g) => g.random(),
        };
        low + (high - low) * u
    }

    /// An integer in `[low, high)`: legacy `randint` (masked rejection) or Generator
    /// `integers` (Lemire), whichever the reference calls.
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        match self {
            EnvRng::Legacy(r) => r.randint(low, high),
            EnvRng::Generator(g) => g.integers(low, high),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// MT19937 and RandomState

const N: usize = 624;
const M: usize = 397;

/// The Mersenne Twister as numpy implements it.
#[derive(Clone)]
pub struct Mt19937 {
    mt: [u32; N],
    pos: usize,
}

impl std::fmt::Debug for Mt19937 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Mt19937 {{ pos: {} }}", self.pos)
    }
}

impl Mt19937 {
    fn init_genrand(s: u32) -> Mt19937 {
        let mut mt = [0u32; N];
        mt[0] = s;
        for i in 1..N {
            mt[i] = 1_812_433_253u32.wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30)).wrapping_add(i as u32);
        }
        Mt19937 { mt, pos: N }
    }

    /// `init_by_array`, which numpy uses for every seed given as a list.
    pub fn from_key(key: &[u32]) -> Mt19937 {
        let mut g = Mt19937::init_genrand(19_650_218);
        let mt = &mut g.mt;
        let (mut i, mut j) = (1usize, 0usize);
        for _ in 0..N.max(key.len()) {
            let prev = mt[i - 1] ^ (mt[i - 1] >> 30);
            mt[i] = (mt[i] ^ prev.wrapping_mul(1_664_525)).wrapping_add(key[j]).wrapping_add(j as u32);
            i += 1;
            j += 1;
            if i >= N {
                mt[0] = mt[N - 1];
                i = 1;
            }
            if j >= key.len() {
                j = 0;
            }
        }
        for _ in 0..N - 1 {
            let prev = mt[i - 1] ^ (mt[i - 1] >> 30);
            mt[i] = (mt[i] ^ prev.wrapping_mul(1_566_083_941)).wrapping_sub(i as u32);
            i += 1;
            if i >= N {
                mt[0] = mt[N - 1];
                i = 1;
            }
        }
        mt[0] = 0x8000_0000;
        g
    }

    fn twist(&mut self) {
        for i in 0..N {
            let y = (self.mt[i] & 0x8000_0000) | (self.mt[(i + 1) % N] & 0x7fff_ffff);
            let mag = if y & 1 != 0 { 0x9908_b0df } else { 0 };
            self.mt[i] = self.mt[(i + M) % N] ^ (y >> 1) ^ mag;
        }
        self.pos = 0;
    }

    /// The next tempered 32-bit output, as `genrand_int32` (twisting the state every 624 outputs).
    pub fn next_u32(&mut self) -> u32 {
        if self.pos == N {
            self.twist();
        }
        let mut y = self.mt[self.pos];
        self.pos += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// Two draws, the first the high word.
    pub fn next_u64(&mut self) -> u64 {
        let hi = u64::from(self.next_u32());
        (hi << 32) | u64::from(self.next_u32())
    }

    /// `genrand_res53`: two draws, 27 then 26 bits.
    pub fn next_double(&mut self) -> f64 {
        let a = f64::from(self.next_u32() >> 5);
        let b = f64::from(self.next_u32() >> 6);
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }
}

/// `numpy.random.RandomState`.
#[derive(Clone, Debug)]
pub struct RandomState {
    mt: Mt19937,
}

/// The two little-endian words of the first 8 bytes of SHA-512 of the seed's decimal text,
/// low word first, with a high word of zero dropped: what gym 0.15.4's `hash_seed` and
/// `_int_list_from_bigint` hand to numpy.
pub fn gym_seed_key(seed: u64) -> Vec<u32> {
    let digest = Sha512::digest(seed.to_string().as_bytes());
    let w0 = u32::from_le_bytes([digest[0], digest[1], digest[2], digest[3]]);
    let w1 = u32::from_le_bytes([digest[4], digest[5], digest[6], digest[7]]);
    match (w0, w1) {
        (_, 0) => vec![w0],
        _ => vec![w0, w1],
    }
}

impl RandomState {
    /// gym 0.15.4 `seeding.np_random(seed)`.
    pub fn gym_seeded(seed: u64) -> RandomState {
        RandomState { mt: Mt19937::from_key(&gym_seed_key(seed)) }
    }

    /// The underlying MT19937, for draws the wrappers here do not cover (advances the same
    /// stream).
    pub fn mt(&mut self) -> &mut Mt19937 {
        &mut self.mt
    }

    /// `random_sample()`.
    pub fn random(&mut self) -> f64 {
        self.mt.next_double()
    }

    /// `randint(low, high)`: masked rejection sampling on single 32-bit draws.
    pub fn randint(&mut self, low: i64, high: i64) -> i64 {
        let span = (high - 1 - low) as u64;
        if span == 0 {
            return low;
        }
        let mask = mask_for(span);
        if span <= 0xffff_ffff {
            if span == 0xffff_ffff {
                return low + i64::from(self.mt.next_u32());
            }
            loop {
                let v = u64::from(self.mt.next_u32()) & mask;
                if v <= span {
                    return low.wrapping_add(v as i64);
                }
            }
        }
        loop {
            let v = self.mt.next_u64() & mask;
            if v <= span {
                return low.wrapping_add(v as i64);
            }
        }
    }
}

fn mask_for(span: u64) -> u64 {
    let mut m = span;
    m |= m >> 1;
    m |= m >> 2;
    m |= m >> 4;
    m |= m >> 8;
    m |= m >> 16;
    m |= m >> 32;
    m
}

// ---------------------------------------------------------------------------------------------
// SeedSequence, PCG64 and Generator

const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;

/// `numpy.random.SeedSequence(seed)` without spawn keys: its entropy pool.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeedSequence {
    /// The four-word entropy pool after mixing, numpy's `SeedSequence.pool`.
    pub pool: [u32; 4],
}

impl SeedSequence {
    /// `SeedSequence(seed)` for a non-negative integer seed: its base-2^32 digits, low first, as
    /// the entropy.
    pub fn new(seed: u128) -> SeedSequence {
        // The seed's base-2^32 digits, low first; `0` is the single word 0.
        let mut entropy = Vec::new();
        let mut rest = seed;
        loop {
            entropy.push(rest as u32);
            rest >>= 32;
            if rest == 0 {
                break;
            }
        }
        SeedSequence::from_entropy(&entropy)
    }

    /// From the seed's entropy words (low first), as numpy coerces an integer seed.
    pub fn from_entropy(entropy: &[u32]) -> SeedSequence {
        let mut hash_const = INIT_A;
        let mut hashmix = |value: u32| -> u32 {
            let mut v = value ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_A);
            v = v.wrapping_mul(hash_const);
            v ^ (v >> 16)
        };
        let mix = |x: u32, y: u32| -> u32 {
            let r = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
            r ^ (r >> 16)
        };
        let mut pool = [0u32; 4];
        for (i, slot) in pool.iter_mut().enumerate() {
            *slot = hashmix(entropy.get(i).copied().unwrap_or(0));
        }
        for src in 0..4 {
            for dst in 0..4 {
                if src != dst {
                    let h = hashmix(pool[src]);
                    pool[dst] = mix(pool[dst], h);
                }
            }
        }
        for &word in entropy.iter().skip(4) {
            for slot in pool.iter_mut() {
                let h = hashmix(word);
                *slot = mix(*slot, h);
            }
        }
        SeedSequence { pool }
    }

    /// `generate_state(n, uint32)`.
    pub fn generate_state_u32(&self, n: usize) -> Vec<u32> {
        let mut hash_const = INIT_B;
        (0..n)
            .map(|i| {
                let mut v = self.pool[i % 4] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                v = v.wrapping_mul(hash_const);
                v ^ (v >> 16)
            })
            .collect()
    }

    /// `generate_state(n, uint64)`: pairs of 32-bit words, low first.
    pub fn generate_state_u64(&self, n: usize) -> Vec<u64> {
        self.generate_state_u32(2 * n).chunks(2).map(|w| u64::from(w[0]) | (u64::from(w[1]) << 32)).collect()
    }
}

const PCG_MULT: u128 = 0x2360_ed05_1fc6_5da4_4385_df64_9fcc_f645;

/// PCG64 (XSL-RR 128/64) with numpy's buffered 32-bit half-words.
#[derive(Clone, Debug)]
pub struct Pcg64 {
    /// The 128-bit LCG state (numpy's `state["state"]["state"]`).
    pub state: u128,
    /// The LCG increment, always odd (numpy's `state["state"]["inc"]`).
    pub inc: u128,
    has_uint32: bool,
    uinteger: u32,
}

impl Pcg64 {
    /// `PCG64(seq)`: seeded from four 64-bit words of `seq.generate_state`, as numpy seeds it.
    pub fn from_seed_sequence(seq: &SeedSequence) -> Pcg64 {
        let g = seq.generate_state_u64(4);
        let init_state = (u128::from(g[0]) << 64) | u128::from(g[1]);
        let init_seq = (u128::from(g[2]) << 64) | u128::from(g[3]);
        let inc = (init_seq << 1) | 1;
        let mut state = inc;
        state = state.wrapping_add(init_state);
        state = state.wrapping_mul(PCG_MULT).wrapping_add(inc);
        Pcg64 { state, inc, has_uint32: false, uinteger: 0 }
    }

    /// Advances the LCG and returns the XSL-RR output of the new state, `next_uint64`.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
        let hi = (self.state >> 64) as u64;
        let lo = self.state as u64;
        (hi ^ lo).rotate_right((self.state >> 122) as u32)
    }

    /// The low half of a fresh 64-bit draw, or the high half buffered from the last one.
    pub fn next_u32(&mut self) -> u32 {
        if self.has_uint32 {
            self.has_uint32 = false;
            return self.uinteger;
        }
        let v = self.next_u64();
        self.has_uint32 = true;
        self.uinteger = (v >> 32) as u32;
        v as u32
    }
}

/// `numpy.random.Generator` over PCG64.
#[derive(Clone, Debug)]
pub struct Generator {
    pcg: Pcg64,
}

impl Generator {
    /// `Generator(PCG64(SeedSequence(seed)))`, Gymnasium's `np_random(seed)`.
    pub fn seeded(seed: u64) -> Generator {
        Generator { pcg: Pcg64::from_seed_sequence(&SeedSequence::new(u128::from(seed))) }
    }

    /// The underlying PCG64, for draws the methods here do not cover (advances the same stream).
    pub fn pcg(&mut self) -> &mut Pcg64 {
        &mut self.pcg
    }

    /// `random()`: 53 bits of one 64-bit draw.
    pub fn random(&mut self) -> f64 {
        (self.pcg.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `integers(low, high)`: Lemire's multiply-shift with rejection.
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        let span = (high - 1 - low) as u64;
        if span == 0 {
            return low;
        }
        let offset = low as u64;
        if span <= 0xffff_ffff {
            if span == 0xffff_ffff {
                return offset.wrapping_add(u64::from(self.pcg.next_u32())) as i64;
            }
            let n = (span + 1) as u32;
            let mut m = u64::from(self.pcg.next_u32()) * u64::from(n);
            let mut left = m as u32;
            if left < n {
                let threshold = (0xffff_ffffu32 - span as u32) % n;
                while left < threshold {
                    m = u64::from(self.pcg.next_u32()) * u64::from(n);
                    left = m as u32;
                }
            }
            return offset.wrapping_add(m >> 32) as i64;
        }
        let n = span.wrapping_add(1);
        let mut m = u128::from(self.pcg.next_u64()) * u128::from(n);
        let mut left = m as u64;
        if left < n {
            let threshold = (u64::MAX - span) % n;
            while left < threshold {
                m = u128::from(self.pcg.next_u64()) * u128::from(n);
                left = m as u64;
            }
        }
        offset.wrapping_add((m >> 64) as u64) as i64
    }
}

#[cfg(test)]
mod tests {
    //! Test vectors from the real numpy (docs/seeding.md section 4).
    use super::*;

    /// A seed and numpy's first draws from it: three `uniform(-1, 1)`, three `random()`, three
    /// bounded integers.
    type DrawCase = (u64, [f64; 3], [f64; 3], [i64; 3]);

    #[test]
    fn gym_keys() {
        assert_eq!(gym_seed_key(0), [547_404_849, 309_914_516]);
        assert_eq!(gym_seed_key(1), [2_739_863_373, 598_274_112]);
        assert_eq!(gym_seed_key(42), [3_917_269_561, 1_772_078_828]);
        assert_eq!(gym_seed_key(1_000_000), [2_027_430_003, 1_886_990_211]);
        assert_eq!(gym_seed_key(4_294_967_295), [3_495_779_345, 543_916_411]);
        assert_eq!(gym_seed_key(4_294_967_296), [3_416_261_515, 3_336_823_287]);
        assert_eq!(gym_seed_key(1_099_511_627_781), [3_562_271_371, 328_333_547]);
    }

    #[test]
    fn mt19937_draws() {
        let mut r = RandomState::gym_seeded(0);
        let got: Vec<u32> = (0..10).map(|_| r.mt().next_u32()).collect();
        assert_eq!(
            got,
            [
                233_474_672,
                1_047_681_358,
                4_146_322_502,
                981_206_075,
                2_717_386_941,
                1_041_400_663,
                1_245_614_988,
                4_173_996_083,
                440_166_534,
                609_322_582
            ]
        );
        let mut r = RandomState::gym_seeded(42);
        let got: Vec<u32> = (0..3).map(|_| r.mt().next_u32()).collect();
        assert_eq!(got, [1_606_933_579, 669_777_689, 2_080_218_221]);
    }

    #[test]
    fn legacy_uniform_random_randint() {
        let cases: [DrawCase; 4] = [
            (
                0,
                [-0.8912798874984336, 0.9307818744846408, 0.26538189116820665],
                [0.05436005625078322, 0.9653909372423204, 0.6326909455841033],
                [5, 8, 9],
            ),
            (
                1,
                [0.6147808714577818, 0.029000143971853687, -0.6177636976883243],
                [0.8073904357288909, 0.5145000719859268, 0.19111815115583786],
                [5, 9, 8],
            ),
            (
                42,
                [-0.25171324378334337, -0.0313228966887249, 0.8415416417224284],
                [0.3741433781083283, 0.48433855165563755, 0.9207708208612142],
                [8, 6, 8],
            ),
            (
                1_000_000,
                [-0.4882708331659962, 0.21547252995234523, -0.5302189917693101],
                [0.2558645834170019, 0.6077362649761726, 0.23489050411534496],
                [6, 5, 7],
            ),
        ];
        for (seed, uniform, random, randint) in cases {
            let mut r = EnvRng::gym(seed);
            let u: Vec<f64> = (0..3).map(|_| r.uniform(-1.0, 1.0)).collect();
            assert_eq!(u, uniform, "seed {seed}");
            let mut r = RandomState::gym_seeded(seed);
            let u: Vec<f64> = (0..3).map(|_| r.random()).collect();
            assert_eq!(u, random, "seed {seed}");
            let mut r = RandomState::gym_seeded(seed);
            let k: Vec<i64> = (0..3).map(|_| r.randint(5, 10)).collect();
            assert_eq!(k, randint, "seed {seed}");
        }
        let mut r = RandomState::gym_seeded(0);
        let k: Vec<i64> = (0..20).map(|_| r.randint(5, 10)).collect();
        assert_eq!(k, [5, 8, 9, 8, 8, 8, 7, 6, 5, 6, 7, 5, 6, 6, 5, 6, 7, 9, 8, 5]);
        let mut r = EnvRng::gym(0);
        assert_eq!((r.integers(5, 10), r.uniform(-1.0, 1.0), r.integers(5, 10)), (5, -0.5121353422792116, 8));
        // A span of one consumes nothing.
        let mut r = RandomState::gym_seeded(0);
        assert_eq!(r.randint(4, 5), 4);
        assert_eq!(r.mt().next_u32(), 233_474_672);
    }

    #[test]
    fn seed_sequence_and_pcg64_state() {
        let s = SeedSequence::new(0);
        assert_eq!(s.pool, [0xfe40_eb07, 0x4f36_3a36, 0x4eb2_009d, 0xc89a_7aa7]);
        assert_eq!(
            s.generate_state_u32(8),
            [0xb0f4_78be, 0xdb2c_d7e7, 0x2c71_ba49, 0xabf4_641a, 0x9d7b_8d41, 0x20c6_ed6d, 0x223c_39d4, 0x2c40_99de]
        );
        assert_eq!(SeedSequence::new(42).pool, [0x631d_3606, 0x07ae_90ae, 0x6fc4_be28, 0x2ced_5c75]);
        let p = Pcg64::from_seed_sequence(&SeedSequence::new(0));
        assert_eq!(p.state, 0x1aa1_b534_5996_452d_0958_5eb7_a695_61e3);
        assert_eq!(p.inc, 0x418d_dadb_3af7_1a82_5881_33bc_4478_73a9);
        let p = Pcg64::from_seed_sequence(&SeedSequence::new(1_000_000));
        assert_eq!(p.state, 0x061a_cbe5_226d_cf2d_fefc_9f87_b5ec_5cd0);
        // Multi-word entropy, including the > 4 word mixing loop.
        assert_eq!(
            SeedSequence::new(4_294_967_296).generate_state_u64(4),
            [0x50ff_846c_ec53_f444, 0x7a49_18db_e827_8562, 0x3bff_9f6c_362e_2b19, 0xbdb1_7753_9a06_54e3]
        );
        assert_eq!(
            SeedSequence::new(18_446_744_073_709_551_623).generate_state_u64(4),
            [0x9f0f_f81b_78ed_de64, 0x51da_55b9_5507_b991, 0xdd22_ffe6_a58e_c4a7, 0xd392_99f1_1e9b_54bd]
        );
        // 2^160 + 3: six words, through the loop for entropy beyond the pool.
        assert_eq!(
            SeedSequence::from_entropy(&[3, 0, 0, 0, 0, 1]).generate_state_u64(4),
            [0x439b_e2ef_c2fa_d8ee, 0xc82d_530b_1416_4897, 0x539b_177f_c055_48b1, 0x767a_c0cc_e85e_f93f]
        );
    }

    #[test]
    fn generator_draws() {
        let mut g = Generator::seeded(0);
        assert_eq!(
            [g.pcg().next_u64(), g.pcg().next_u64(), g.pcg().next_u64()],
            [11_749_869_230_777_074_271, 4_976_686_463_289_251_617, 755_828_109_848_996_024]
        );
        let cases: [DrawCase; 3] = [
            (
                0,
                [0.2739233746429086, -0.4604265724722594, -0.9180529521276106],
                [0.6369616873214543, 0.2697867137638703, 0.04097352393619469],
                [9, 8, 7],
            ),
            (
                1,
                [0.023643249400513433, 0.9009273926518706, -0.7116807745607325],
                [0.5118216247002567, 0.9504636963259353, 0.14415961271963373],
                [7, 7, 8],
            ),
            (
                42,
                [0.5479120971119267, -0.12224312049589536, 0.7171958398227649],
                [0.7739560485559633, 0.4388784397520523, 0.8585979199113825],
                [5, 8, 8],
            ),
        ];
        for (seed, uniform, random, integers) in cases {
            let mut r = EnvRng::gymnasium(seed);
            assert_eq!((0..3).map(|_| r.uniform(-1.0, 1.0)).collect::<Vec<_>>(), uniform);
            let mut g = Generator::seeded(seed);
            assert_eq!((0..3).map(|_| g.random()).collect::<Vec<_>>(), random);
            let mut g = Generator::seeded(seed);
            assert_eq!((0..3).map(|_| g.integers(5, 10)).collect::<Vec<_>>(), integers);
        }
        let mut g = Generator::seeded(0);
        let k: Vec<i64> = (0..20).map(|_| g.integers(5, 10)).collect();
        assert_eq!(k, [9, 8, 7, 6, 6, 5, 5, 5, 5, 9, 8, 9, 7, 8, 9, 8, 8, 7, 7, 9]);
        let mut r = EnvRng::gymnasium(0);
        let got = (r.integers(5, 10), r.uniform(-1.0, 1.0), r.integers(5, 10), r.uniform(-1.0, 1.0), r.integers(5, 10));
        assert_eq!(got, (9, -0.4604265724722594, 8, -0.9180529521276106, 5));
        let mut g = Generator::seeded(0);
        assert_eq!([g.integers(-9999, 9999), g.integers(-9999, 9999), g.integers(-9999, 9999)], [7011, 2738, 222]);
        let mut g = Generator::seeded(1);
        assert_eq!([g.integers(-9999, 9999), g.integers(-9999, 9999), g.integers(-9999, 9999)], [-537, 236, 5102]);
    }
}
