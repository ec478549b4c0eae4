import numpy as np

from s2m_export import noise

# Pinned: the Rust generator (s2m_core::noise) must print the same numbers.
SEED0_HEAD = [
    -0.45275774598121643, 0.20776604115962982, 2.6506059169769287, -0.4904228150844574,
    -0.9886041283607483, 1.8721014261245728, 0.2524627149105072, -1.853424310684204,
]
SEED1234_HEAD = [-0.6610673069953918, -0.43656182289123535, -0.6182602643966675, 1.677919626235962]


def test_splitmix64_words():
    # SplitMix64 seeded with 0: the well-known first outputs.
    w = noise.words(0, np.array([0, 1], dtype=np.uint64))
    assert int(w[0]) == 0xE220A8397B1DCDAF
    assert int(w[1]) == 0x6E789E6AA1B965F4


def test_first_normals_pinned():
    assert noise.normals(0, 8).tolist() == SEED0_HEAD  # exact float32 values
    assert noise.normals(1234, 4).tolist() == SEED1234_HEAD


def test_wrapping_seed_and_offsets():
    top = noise.normals(2**64 - 1, 2)
    assert top.tolist() == [0.4038981795310974, -0.24716992676258087]
    assert np.array_equal(noise.normals(1234, 3, start=5), noise.normals(1234, 8)[5:])
    assert noise.normals(5, 10).dtype == np.float32


def test_uniform_range():
    # (0, 1]: never 0 (so ln u1 is finite); the top word rounds to exactly 1.0 in float64
    # ((2^53 - 1) + 0.5 is a tie, rounded to even = 2^53) - Rust's f64 arithmetic does the same.
    w = np.array([0, 2**64 - 1, (2**52 + 1) << 11], dtype=np.uint64)
    u = noise.uniform(w)
    assert u[0] == 2.0**-54 and u[1] == 1.0 and u[2] == (2.0**52 + 2) * 2.0**-53


def test_sample_and_batch_layout():
    a = noise.sample_noise(7, 3, 4, 129)
    assert a.shape == (4, 4, 129)
    assert np.array_equal(a.reshape(-1), noise.normals(7, 4 * 4 * 129))
    b = noise.batch_noise(7, 2, 3, 4, 129)
    assert np.array_equal(b[0], a) and np.array_equal(b[1], noise.sample_noise(8, 3, 4, 129))


def test_statistics():
    x = noise.normals(99, 200_000).astype(np.float64)
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1.0) < 0.01
