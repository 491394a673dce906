"""Scene datasets and the Lightning datamodule that feeds every training config.

`SceneDataModule` points at a dataset folder (``train/ val/ test/ test-hard/`` of scene shards,
optionally a ``manifest.json`` with checksums and a ``stats.json``). With ``generate: true`` and
no dataset at the root, it generates the embedded synthetic benchmark there first
(`feax.data.synthetic`), so ``feax fit --config configs/il.yaml`` works on a fresh machine.
"""

from __future__ import annotations

import bisect
import os
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Sequence

import lightning.pytorch as pl
import numpy as np
from torch.utils.data import DataLoader, Dataset

from feax.data.augment import SceneAugmentation
from feax.data.batch import collate_scenes
from feax.data.features import FeatureStore
from feax.data.limits import clip_text
from feax.data.raster import RasterConfig, bev_raster
from feax.data.scene import Scene, read_scenes
from feax.data.synthetic.generate import (
    DEFAULT_REFERENCE_SPLITS,
    GENERATOR,
    GENERATOR_VERSION,
    generate_dataset,
    generation_plan,
)
from feax.data.synthetic.manifest import (
    DatasetIntegrityError,
    compute_expert_stats,
    read_manifest,
    read_stats,
    split_shard_files,
    write_stats,
)
from feax.types import SceneBatch

DEFAULT_DATA_DIR_ENV = "FEAX_DATA"
# one cache folder per generator version: a newer generator never mixes with older shards
DEFAULT_DATASET_NAME = f"synthetic-v{GENERATOR_VERSION}"


def default_data_root() -> Path:
    """``$FEAX_DATA`` if set, else ``~/.cache/feax/synthetic-v<generator version>``."""
    env = os.environ.get(DEFAULT_DATA_DIR_ENV)
    if env:
        return Path(env).expanduser()
    return Path("~/.cache/feax").expanduser() / DEFAULT_DATASET_NAME


def _feature_lookup(store: Any, token: str) -> tuple[np.ndarray, np.ndarray]:
    """(features (S, C) float32, mask (S,) bool) of one token from a `FeatureStore`."""
    got = store.get(token)
    if got is None:
        raise KeyError(
            f"feature store {getattr(store, 'root', store)!s}: no features for scene token {clip_text(token)!r}"
        )
    if isinstance(got, dict):
        feats, mask = got["features"], got.get("mask", got.get("features_mask"))
    elif isinstance(got, tuple):
        feats, mask = got[0], (got[1] if len(got) > 1 else None)
    else:
        feats, mask = got, None
    feats = np.asarray(feats, np.float32)
    mask = np.ones(feats.shape[0], bool) if mask is None else np.asarray(mask, bool)
    return feats, mask


class SceneDataset(Dataset):
    """Scenes of one split (a list of shard / scene files), each item a `Scene` plus extras.

    Args:
        files: scene files (single scenes or shards), read in order.
        counts: number of scenes in each file when known (from a manifest), to index lazily;
            None reads every file once to count.
        in_memory: keep all scenes in memory (fast random access); otherwise shards are read on
            demand with a small LRU cache (better with sequential access).
        max_scenes: use only the first `max_scenes` scenes (quick runs).
        transform: optional ``scene -> extras dict`` computed per item (rasters, features).
        augment: optional perturbation applied to each item's scene before `transform`
            (training only); item i's k-th read draws from ``default_rng([seed, i, k])``, so
            every epoch sees a new perturbation and a run is reproducible with 0 workers.
        seed: seed of the augmentation draws.
    """

    def __init__(
        self,
        files: Sequence[str | os.PathLike],
        counts: Sequence[int] | None = None,
        in_memory: bool = True,
        max_scenes: int | None = None,
        transform: Callable[[Scene], dict[str, np.ndarray]] | None = None,
        cache_shards: int = 4,
        augment: SceneAugmentation | None = None,
        seed: int = 0,
    ) -> None:
        self.files = [Path(f) for f in files]
        self.transform = transform
        self.augment = augment
        self.seed = int(seed)
        self._draws: dict[int, int] = {}
        self._scenes: list[Scene] | None = None
        self._cache: OrderedDict[int, list[Scene]] = OrderedDict()
        self._cache_size = max(1, cache_shards)
        if in_memory:
            scenes: list[Scene] = []
            for f in self.files:
                if max_scenes is not None and len(scenes) >= max_scenes:
                    break
                scenes.extend(read_scenes(f))
            self._scenes = scenes[:max_scenes] if max_scenes is not None else scenes
            self._len = len(self._scenes)
        else:
            if counts is None:
                counts = [len(read_scenes(f)) for f in self.files]
            self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(int).tolist()
            total = self._starts[-1]
            self._len = total if max_scenes is None else min(total, max_scenes)

    def __len__(self) -> int:
        return self._len

    def scene(self, index: int) -> Scene:
        if index < 0:
            index += self._len
        if not 0 <= index < self._len:
            raise IndexError(f"scene index {index} out of range for {self._len} scenes")
        if self._scenes is not None:
            return self._scenes[index]
        f = bisect.bisect_right(self._starts, index) - 1
        shard = self._cache.get(f)
        if shard is None:
            shard = read_scenes(self.files[f])
            self._cache[f] = shard
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(f)
        return shard[index - self._starts[f]]

    def __getitem__(self, index: int) -> tuple[Scene, dict[str, np.ndarray]]:
        sc = self.scene(index)
        if self.augment is not None:
            k = self._draws.get(index, 0)
            self._draws[index] = k + 1
            sc = self.augment(sc, np.random.default_rng([self.seed, int(index), k]))
        return sc, (self.transform(sc) if self.transform is not None else {})

    def scenes(self) -> list[Scene]:
        return [self.scene(i) for i in range(len(self))]


def collate(items: Sequence[tuple[Scene, dict[str, np.ndarray]]]) -> SceneBatch:
    """Collate (scene, extras) items into a `SceneBatch` (extras stacked into ``batch.extras``)."""
    scenes = [s for s, _ in items]
    extras = [dict(e) for _, e in items]
    if any(extras):
        # ragged leading dims (e.g. VLM feature tokens S per scene) are zero-padded; masks pad False
        for key in extras[0]:
            shapes = {np.shape(e[key]) for e in extras}
            if len(shapes) > 1 and len({sh[1:] for sh in shapes}) == 1:
                n = max(sh[0] for sh in shapes)
                for e in extras:
                    a = np.asarray(e[key])
                    e[key] = np.concatenate([a, np.zeros((n - a.shape[0],) + a.shape[1:], a.dtype)], 0)
    return collate_scenes(scenes, extras if any(extras) else None)


class SceneExtras:
    """Per-scene observation extras: BEV raster and cached VLM features (picklable for workers).

    The transform a `SceneDataModule`'s datasets apply (`SceneDataModule.extras_transform`).
    """

    def __init__(self, bev: Any = None, features_dir: str | None = None) -> None:
        self.bev = bev
        self.features_dir = features_dir
        self._store: FeatureStore | None = None

    def __call__(self, scene: Scene) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        if self.bev is not None:
            out["bev"] = np.asarray(bev_raster(scene, self.bev), np.float32)
        if self.features_dir is not None:
            if self._store is None:
                self._store = FeatureStore(self.features_dir)
            feats, mask = _feature_lookup(self._store, scene.token)
            out["features"] = feats
            out["features_mask"] = mask
        return out

    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_store"] = None  # each worker opens its own store
        return d


_Extras = SceneExtras  # its name before it was public


class SceneDataModule(pl.LightningDataModule):
    """Train / val / test / test-hard loaders over a dataset folder of scene shards.

    Args:
        root: dataset folder with ``train/ val/ test/ test-hard/`` sub-folders of scene files
            (and ``manifest.json``, ``stats.json`` when generated by feax). Default:
            ``$FEAX_DATA`` or ``~/.cache/feax/synthetic-v<generator version>`` (one folder per
            generator version).
        generate: when `root` holds no complete dataset, generate the synthetic benchmark there
            (sizes and seed below). With False, a missing dataset is an error.
        train_size, val_size, test_size, test_hard_size: scenes per split when generating.
        seed: master seed of the generation (same seed, same bytes).
        shard_size: scenes per shard file when generating.
        reference_splits: splits that get PDM-Closed references at generation (default: val,
            test, test-hard; the scorer computes missing ones on the fly).
        curvature_filter: the generator's curvature rejection when generating: "off" (default,
            every expert kept, as NAVSIM) or "faithful" (`feax.data.synthetic.scenes`).
        batch_size: scenes per batch (all loaders).
        eval_batch_size: batch size of val/test/predict loaders (default: `batch_size`).
        num_workers: DataLoader worker processes.
        bev: BEV raster config (`feax.data.raster.RasterConfig`); when set each sample gets
            ``extras["bev"]`` (C, H, W).
        features_dir: folder of cached VLM features (`feax.data.features.FeatureStore`); when set
            each sample gets ``extras["features"]`` (S, C) and ``extras["features_mask"]`` (S,).
        augment: perturbations of the training scenes (`feax.data.augment.SceneAugmentation`:
            rotation, offset, lane-width scale, dropped lanes, acceleration noise); None for none.
            Only the fit split is augmented.
        max_scenes: use at most this many scenes per split (quick runs); None for all.
        max_train_scenes: overrides `max_scenes` for the train split.
        train_split, val_split, test_split, predict_split: which folder each stage reads.
        in_memory: load whole splits into memory (fast shuffling) instead of shard by shard.
        verify_checksums: check every shard's sha256 against the manifest before reading.
        shuffle: shuffle the train loader.
        pin_memory, persistent_workers: passed to the DataLoaders.
    """

    def __init__(
        self,
        root: str | None = None,
        generate: bool = True,
        train_size: int = 8000,
        val_size: int = 500,
        test_size: int = 1000,
        test_hard_size: int = 500,
        seed: int = 0,
        shard_size: int = 250,
        reference_splits: list[str] | None = None,
        curvature_filter: str = "off",
        batch_size: int = 32,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        bev: RasterConfig | None = None,
        features_dir: str | None = None,
        augment: SceneAugmentation | None = None,
        max_scenes: int | None = None,
        max_train_scenes: int | None = None,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str = "test",
        predict_split: str = "test",
        in_memory: bool = True,
        verify_checksums: bool = True,
        shuffle: bool = True,
        pin_memory: bool = False,
        persistent_workers: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(logger=False)
        self.root = Path(root).expanduser() if root else default_data_root()
        self.generate = generate
        self.sizes = {"train": train_size, "val": val_size, "test": test_size, "test-hard": test_hard_size}
        self.seed = seed
        self.shard_size = shard_size
        self.reference_splits = reference_splits
        self.curvature_filter = curvature_filter
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.bev = bev
        self.features_dir = features_dir
        self.augment = augment
        self.max_scenes = max_scenes
        self.max_train_scenes = max_train_scenes
        self.splits = {"fit": train_split, "validate": val_split, "test": test_split, "predict": predict_split}
        self.in_memory = in_memory
        self.verify_checksums = verify_checksums
        self.shuffle = shuffle
        self.pin_memory = pin_memory
        self.persistent_workers = persistent_workers and num_workers > 0
        self.stats: dict[str, list[float]] | None = None
        self.datasets: dict[str, SceneDataset] = {}

    # ------------------------------------------------------------------------------ preparation
    def _eval_only(self) -> bool:
        """Whether `root` is a folder of scene files without a train split (no manifest, no
        ``train/``): real scenes converted for evaluation. It can be tested, validated and
        predicted on (the normaliser comes from the checkpoint), never generated into or fitted."""
        if read_manifest(self.root) is not None or (self.root / self.splits["fit"]).is_dir():
            return False
        return self.root.is_dir() and (
            any(self.root.glob("*.npz")) or any((self.root / s).is_dir() for s in self.splits.values())
        )

    def _dataset_present(self) -> bool:
        man = read_manifest(self.root)
        if man is not None:
            if man.complete and man.generator == GENERATOR and man.generator_version != GENERATOR_VERSION:
                warnings.warn(
                    f"{self.root} was generated by {GENERATOR} version {man.generator_version}; this feax generates "
                    f"version {GENERATOR_VERSION} (delete the folder or point root elsewhere to regenerate)",
                    stacklevel=2,
                )
            return man.complete
        return (self.root / self.splits["fit"]).is_dir()

    def prepare_data(self) -> None:
        """Generate the default dataset if missing (rank 0 only), then make sure stats exist."""
        if self._eval_only():
            return  # scene files to evaluate: nothing to generate, no train split to take stats from
        if not self._dataset_present():
            if not self.generate:
                raise FileNotFoundError(
                    f"no dataset at {self.root} (expected a manifest.json or a {self.splits['fit']}/ folder of scene "
                    f"files); set data.init_args.generate: true or run `feax generate --out {self.root}`"
                )
            refs = DEFAULT_REFERENCE_SPLITS if self.reference_splits is None else self.reference_splits
            sizes = {k: v for k, v in self.sizes.items() if v > 0}
            print(self.generation_plan([r for r in refs if r in sizes]), flush=True)
            generate_dataset(
                self.root,
                sizes,
                seed=self.seed,
                shard_size=self.shard_size,
                progress=True,
                reference_splits=[r for r in refs if r in sizes],
                curvature_filter=self.curvature_filter,
            )
        if read_stats(self.root) is None:
            self._compute_stats()

    def generation_plan(self, reference_splits: Sequence[str]) -> str:
        """What `prepare_data` is about to generate, where, about how long it takes and how to skip
        it: printed before a first run generates the default dataset."""
        return generation_plan(
            self.root, {k: v for k, v in self.sizes.items() if v > 0}, self.seed, self.shard_size, reference_splits
        )

    def _compute_stats(self) -> dict[str, list[float]]:
        files = [f for f, _ in split_shard_files(self.root, self.splits["fit"], verify=self.verify_checksums)]
        stats = compute_expert_stats(np.stack([s.expert_future for s in read_scenes(f)]) for f in files)
        write_stats(self.root, stats)
        return stats

    def _split_entries(self, split: str) -> list[tuple[Path, int]]:
        """(scene file, count) of a split folder; in an evaluation-only folder without that
        sub-folder (`_eval_only`), the scene files directly in `root` stand for every split."""
        if self._eval_only() and not (self.root / split).is_dir():
            if split == self.splits["fit"]:
                raise FileNotFoundError(
                    f"{self.root} holds scene files but no {split}/ split: it can be evaluated "
                    f"(feax test / validate / predict with --ckpt_path) but not trained on"
                )
            return [(f, len(read_scenes(f))) for f in sorted(self.root.glob("*.npz"))]
        return split_shard_files(self.root, split, verify=self.verify_checksums)

    def _make(self, split: str, limit: int | None) -> SceneDataset:
        entries = self._split_entries(split)
        if not entries:
            raise DatasetIntegrityError(f"dataset {self.root}: split {split!r} has no scene files")
        files, counts = zip(*entries)
        return SceneDataset(
            files,
            counts=counts,
            in_memory=self.in_memory,
            max_scenes=limit,
            transform=self.extras_transform(),
            augment=self.augment if split == self.splits["fit"] else None,
            seed=self.seed,
        )

    def extras_transform(self) -> SceneExtras | None:
        """The per-scene transform of this datamodule's datasets (BEV raster, cached features), or
        None when it adds nothing (evaluation and pictures apply the same one)."""
        return SceneExtras(self.bev, self.features_dir) if (self.bev is not None or self.features_dir) else None

    def setup(self, stage: str | None = None) -> None:
        """Open the split(s) of `stage` (all when None) and load the normalisation statistics.

        In an evaluation-only folder (scene files, no train split) `stats` stays None: the
        planner's normaliser comes from the checkpoint."""
        eval_only = self._eval_only()
        if not eval_only and not self._dataset_present():
            self.prepare_data()  # single-process use without a Trainer
        self.stats = read_stats(self.root)
        if self.stats is None and not eval_only:
            self.stats = self._compute_stats()
        wanted = {"fit": ["fit", "validate"], "validate": ["validate"], "test": ["test"], "predict": ["predict"]}
        stages = wanted.get(stage, list(self.splits)) if stage else list(self.splits)
        if eval_only and not stage:
            stages = [st for st in stages if st != "fit"]
        for st in stages:
            split = self.splits[st]
            if split in self.datasets:
                continue
            limit = self.max_train_scenes if (st == "fit" and self.max_train_scenes is not None) else self.max_scenes
            self.datasets[split] = self._make(split, limit)

    # ------------------------------------------------------------------------------ loaders
    def dataset(self, split: str) -> SceneDataset:
        """The dataset of a split folder name (opened on first use)."""
        if split not in self.datasets:
            self.datasets[split] = self._make(split, self.max_scenes)
        return self.datasets[split]

    def _loader(self, split: str, batch_size: int, shuffle: bool) -> DataLoader:
        return DataLoader(
            self.dataset(split),
            batch_size=batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=collate,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.splits["fit"], self.batch_size, self.shuffle)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.splits["validate"], self.eval_batch_size, False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.splits["test"], self.eval_batch_size, False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.splits["predict"], self.eval_batch_size, False)

    def loader(self, split: str, batch_size: int | None = None, shuffle: bool = False) -> DataLoader:
        """A loader over any split folder (e.g. ``test-hard``)."""
        return self._loader(split, batch_size or self.eval_batch_size, shuffle)

    def transfer_batch_to_device(self, batch: Any, device: Any, dataloader_idx: int) -> Any:
        if isinstance(batch, SceneBatch):
            return batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)
