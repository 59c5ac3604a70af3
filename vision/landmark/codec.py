"""The landmark code: 256 ids <-> black/green cell patterns (paper section 2.2).

The paper's landmarks carry a "chessboard-like pattern" whose fields are black or green "according to the
unique code of the given landmark", and "up to 256 unique landmarks may co-exist". This module fixes that
code for the 3 x 6 grid of ``layout.LandmarkLayout``:

- Cell (row r, col c) is bit k = r * 3 + c of a codeword (True / 1 = black). Turning the sheet upside down
  (180 deg) maps cell k to cell 17 - k: it reverses the 18-bit word.
- The 256 codewords are chosen so that the 512 words {codewords} U {their 180-deg rotations} have minimum
  Hamming distance ``MIN_DISTANCE`` = 5: any 1..4 misread cells give an invalid word, never another id and
  never the wrong orientation, and the orientation of a valid read is unambiguous (no codeword is
  180-symmetric; each is >= 5 cells from its own rotation).
- Every codeword has at least 3 black and at least 3 green cells (no degenerate, all-one-colour pattern).

Construction. The 512 words are a coset L + e of a binary linear [18, 9, 5] code L that is invariant under
the rotation (word reversal); the coset is rotation-invariant and contains no rotation-symmetric word, so
it splits into 256 pairs {w, rot(w)}. The id of a pair is its rank among the pairs ordered by the smaller
integer of each pair, and that smaller word is the upright codeword. L and e were found by
``search_construction()`` (a seeded search with its own SplitMix64 generator, so the result does not
depend on NumPy's random streams) and are frozen below as ``_BASIS`` and ``_COSET``: printed landmarks
keep their ids forever; a test checks that the search still reproduces them.

Why 5: 256 ids in two orientations need 512 words. With 15 cells (3 x 5) at most A(15, 5) = 256 words can
be 5 apart, so 4 is the best there. With 18 cells 5 is reached; 6 is not excluded by the known bounds on
A(18, 6), but 1.5 million trials of this search found no rotation-invariant linear code reaching it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

ROWS = 6
COLS = 3
N_CELLS = ROWS * COLS
N_IDS = 256
MIN_DISTANCE = 5
MIN_CELLS_PER_COLOUR = 3

_MASK = (1 << N_CELLS) - 1
#: Reduced row-echelon basis of the rotation-invariant linear [18, 9, 5] code L (bit k = cell k).
_BASIS: tuple[int, ...] = (132149, 66631, 33078, 17791, 9340, 4451, 2395, 618, 157)
#: A word of the coset L + e that holds the 512 codewords and their rotations.
_COSET: int = 39
#: Seed of ``search_construction`` that produced ``_BASIS`` and ``_COSET``.
SEARCH_SEED = 1


@dataclass(frozen=True)
class DecodeResult:
    """Result of ``decode``.

    Attributes:
        id: the landmark id when ``valid``, else None (never a guess).
        rotated: True when the nearest codeword matched the grid read upside down (180 deg).
        distance: Hamming distance (cells) to the nearest codeword in either orientation.
        valid: distance == 0.
        nearest_id: id of the nearest codeword (diagnostics only; with distance >= 1 it is ambiguous up to
            MIN_DISTANCE - 1 errors and must not be taken as the landmark's id).
    """

    id: int | None
    rotated: bool
    distance: int
    valid: bool
    nearest_id: int


# ---- bit helpers -----------------------------------------------------------------------------------

_POP8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)


def popcount(words: np.ndarray | int) -> np.ndarray:
    """Number of set bits of each non-negative word (< 2**24), vectorised."""
    w = np.asarray(words, dtype=np.int64)
    return _POP8[w & 0xFF] + _POP8[(w >> 8) & 0xFF] + _POP8[(w >> 16) & 0xFF]


def rotate_words(words: np.ndarray | int) -> np.ndarray:
    """The 18-bit words read with the sheet turned by 180 deg (cell k -> cell 17 - k: bit reversal)."""
    w = np.asarray(words, dtype=np.int64)
    out = np.zeros_like(w)
    for k in range(N_CELLS):
        out |= ((w >> k) & 1) << (N_CELLS - 1 - k)
    return out


def _rot_int(w: int) -> int:
    return int(format(w, f"0{N_CELLS}b")[::-1], 2)


def bits_to_word(bits: np.ndarray) -> int:
    """Integer word (bit k = cell k, row-major) of a (ROWS, COLS) bool grid (True = black)."""
    b = np.asarray(bits)
    if b.shape != (ROWS, COLS):
        raise ValueError(f"expected a ({ROWS}, {COLS}) cell grid, got shape {b.shape}")
    flat = b.astype(bool).ravel()
    return int(np.sum(flat.astype(np.int64) << np.arange(N_CELLS, dtype=np.int64)))


def word_to_bits(word: int) -> np.ndarray:
    """(ROWS, COLS) bool grid (True = black) of an integer word."""
    return (((int(word) >> np.arange(N_CELLS)) & 1).astype(bool)).reshape(ROWS, COLS)


# ---- construction ----------------------------------------------------------------------------------


def _echelon(gens: list[int]) -> tuple[int, ...]:
    """Reduced row-echelon basis (pivot = highest bit, pivots cleared elsewhere), descending."""
    basis: list[int] = []
    for g in gens:
        for b in basis:
            g = min(g, g ^ b)
        if g:
            basis = [min(b, b ^ g) for b in basis]
            basis.append(g)
            basis.sort(reverse=True)
    return tuple(basis)


def _span(basis: tuple[int, ...]) -> np.ndarray:
    words = np.zeros(1, dtype=np.int64)
    for b in basis:
        words = np.concatenate([words, words ^ b])
    return words


def _reduce(x: np.ndarray, basis: tuple[int, ...]) -> np.ndarray:
    """Canonical coset label of each word: reduce by the echelon basis (zero on the pivot bits)."""
    x = x.copy()
    for b in basis:
        p = 1 << (b.bit_length() - 1)
        x = np.where(x & p, x ^ b, x)
    return x


def _best_coset(basis: tuple[int, ...]) -> int | None:
    """Among the cosets of span(basis) that are rotation-invariant, hold no rotation-symmetric word and
    only words with >= MIN_CELLS_PER_COLOUR cells of each colour, the one with the most balanced extreme
    weights (smallest label on ties); None if there is none."""
    allw = np.arange(1 << N_CELLS, dtype=np.int64)
    lab = _reduce(allw, basis)
    pc = popcount(allw)
    size = 1 << N_CELLS
    minw = np.full(size, N_CELLS + 1)
    maxw = np.full(size, -1)
    np.minimum.at(minw, lab, pc)
    np.maximum.at(maxw, lab, pc)
    n_sym = np.bincount(lab, weights=(rotate_words(allw) == allw), minlength=size)
    labels = np.unique(lab)
    invariant = _reduce(rotate_words(labels), basis) == labels
    ok = (
        invariant
        & (n_sym[labels] == 0)
        & (minw[labels] >= MIN_CELLS_PER_COLOUR)
        & (maxw[labels] <= N_CELLS - MIN_CELLS_PER_COLOUR)
    )
    if not ok.any():
        return None
    cand = labels[ok]
    score = np.minimum(minw[cand], N_CELLS - maxw[cand])
    return int(cand[score == score.max()].min())


class _SplitMix64:
    """Tiny self-contained PRNG (Steele, Lea & Flood 2014), so the search never depends on NumPy streams."""

    def __init__(self, seed: int) -> None:
        self.state = seed & 0xFFFFFFFFFFFFFFFF

    def next(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        return z ^ (z >> 31)


def search_construction(
    seed: int = SEARCH_SEED, n_candidates: int = 16, max_trials: int = 200_000
) -> tuple[tuple[int, ...], int]:
    """Seeded search for (basis of L, coset word) as described in the module docstring.

    Each trial spans L by 4 random words g_i, their rotations and one random rotation-symmetric word (so L
    is rotation-invariant). A trial is a candidate when L has dimension 9, minimum weight >=
    MIN_DISTANCE and an admissible coset (see ``_best_coset``). Of the first ``n_candidates`` candidates the
    search keeps the one with the fewest words of weight MIN_DISTANCE (fewest undetectable 5-cell
    misreads), then the most balanced coset, then the earliest. Takes about 2 s; the result is
    frozen as ``_BASIS``, ``_COSET``.
    """
    rng = _SplitMix64(seed)
    half = N_CELLS // 2
    best: tuple[tuple[int, int, int], tuple[int, ...], int] | None = None
    found = 0
    for trial in range(max_trials):
        gs = [rng.next() & _MASK for _ in range(4)]
        v = rng.next() & ((1 << half) - 1)
        h = v | _rot_int(v)
        basis = _echelon(gs + [_rot_int(g) for g in gs] + [h])
        if len(basis) != 9:
            continue
        weights = popcount(_span(basis)[1:])
        if int(weights.min()) < MIN_DISTANCE:
            continue
        coset = _best_coset(basis)
        if coset is None:
            continue
        w = popcount(_span(basis) ^ coset)
        balance = int(min(w.min(), N_CELLS - w.max()))
        key = (int(np.sum(weights == MIN_DISTANCE)), -balance, trial)
        if best is None or key < best[0]:
            best = (key, basis, coset)
        found += 1
        if found == n_candidates:
            break
    if best is None:
        raise RuntimeError(f"no construction found in {max_trials} trials (seed {seed})")
    return best[1], best[2]


@functools.cache
def _tables() -> tuple[np.ndarray, np.ndarray]:
    """(upright codewords (256,), rotated codewords (256,)) as int64 words, index = id."""
    words = _span(_BASIS) ^ _COSET
    rep = np.unique(np.minimum(words, rotate_words(words)))
    if rep.size != N_IDS:  # pragma: no cover - guards the frozen constants
        raise RuntimeError(f"codebook construction gave {rep.size} pairs, expected {N_IDS}")
    rep.setflags(write=False)
    rot = rotate_words(rep)
    rot.setflags(write=False)
    return rep, rot


def codewords() -> np.ndarray:
    """(256,) read-only int64 array: the upright codeword (bit k = cell k) of each id."""
    return _tables()[0]


# ---- public API ------------------------------------------------------------------------------------


def _check_id(landmark_id: int) -> int:
    if isinstance(landmark_id, bool) or not isinstance(landmark_id, int | np.integer):
        raise ValueError(f"landmark id must be an integer in 0..{N_IDS - 1}, got {landmark_id!r}")
    if not 0 <= int(landmark_id) < N_IDS:
        raise ValueError(f"landmark id {landmark_id} is out of range 0..{N_IDS - 1}")
    return int(landmark_id)


def encode(landmark_id: int) -> np.ndarray:
    """(ROWS, COLS) bool grid of the landmark's cells, True = black, row 0 at the top of the upright sheet
    (paper section 2.2). Raises ValueError naming ``landmark_id`` if it is not in 0..255."""
    return word_to_bits(int(codewords()[_check_id(landmark_id)]))


def decode(bits: np.ndarray) -> DecodeResult:
    """Read a (ROWS, COLS) grid of cells (True = black) as sampled in the image, row 0 at the top.

    Valid only at distance 0 from a codeword, upright or rotated by 180 deg (``rotated``); otherwise
    ``id`` is None and ``distance``/``nearest_id`` describe the nearest codeword. Since all codewords and
    rotations are >= MIN_DISTANCE apart, 1..MIN_DISTANCE-1 misread cells are always reported invalid.
    """
    w = bits_to_word(bits)
    up, rot = _tables()
    d_up = popcount(up ^ w)
    d_rot = popcount(rot ^ w)
    i_up = int(np.argmin(d_up))
    i_rot = int(np.argmin(d_rot))
    rotated = bool(d_rot[i_rot] < d_up[i_up])
    i, d = (i_rot, int(d_rot[i_rot])) if rotated else (i_up, int(d_up[i_up]))
    valid = d == 0
    return DecodeResult(id=i if valid else None, rotated=rotated, distance=d, valid=valid, nearest_id=i)
