"""Where the trials' checkpoints live: a folder (HOME/artifacts unless told otherwise, or
`file:///PATH`) or an S3 bucket (`s3://BUCKET/PREFIX`: AWS or any S3-compatible store), one
URL per study.

A study created with an artifact URL records it (a URL never holds a credential: boto3 finds
those the way it always does, from AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL for
an S3-compatible store, or its config files), so workers, `export`, `report`, `plot` and the
dashboard on any host use the same store without being told; `--artifacts` or
$SWIFTDIFF_ARTIFACTS override the record. A study without one uses each host's HOME/artifacts.
An S3 store also carries the study's cached teacher, for hosts whose home lacks it.
"""

import hashlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import BinaryIO
from urllib.parse import unquote, urlsplit

import optuna
from optuna.artifacts.exceptions import ArtifactNotFound

from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole
from swiftdiff.locations import ARTIFACTS_ENV
from swiftdiff.records import StudyRecord


class ArtifactStoreError(SwiftDiffError):
    """An artifact URL that is malformed, or a store that cannot be reached or refuses us."""


class WholeFileArtifactStore(optuna.artifacts.FileSystemArtifactStore):
    """Optuna's file-system store, writing each artifact to a temporary name and renaming it: a
    disk that fills or turns read-only in the middle leaves no part of a checkpoint behind."""

    def __init__(self, folder: Path) -> None:
        if folder.exists() and not folder.is_dir():
            raise ArtifactStoreError(f"artifact store {folder.resolve().as_uri()} is a file, not a folder")
        super().__init__(str(folder))
        self.folder = folder
        self.url = folder.resolve().as_uri()

    def write(self, artifact_id: str, content_body: BinaryIO) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)  # made by the first write: a refused command makes nothing
        with written_whole(self.folder / artifact_id) as partial, partial.open("wb") as file:
            shutil.copyfileobj(content_body, file)

    def check(self) -> None:
        """Nothing to ask in advance: a folder that cannot take a checkpoint fails that trial, with why."""


class S3ArtifactStore(optuna.artifacts.Boto3ArtifactStore):
    """Optuna's S3 store with every key under `prefix`. S3 makes an object visible only once its
    upload is complete, so a store stopped mid-upload lists nothing partial."""

    def __init__(self, bucket: str, prefix: str) -> None:
        try:
            import boto3
        except ImportError:
            raise ArtifactStoreError(f"s3://{bucket} needs boto3: pip install 'swiftdiff[s3]'") from None
        import botocore.exceptions

        try:
            client = boto3.session.Session().client("s3")  # its own session: credentials as they are now
        except (ValueError, botocore.exceptions.BotoCoreError) as error:  # a malformed endpoint URL, a bad config
            raise ArtifactStoreError(f"cannot open s3://{bucket}: {error}") from None
        super().__init__(bucket, client=client)
        self.prefix = prefix.strip("/")
        self.url = f"s3://{bucket}/{self.prefix}" if self.prefix else f"s3://{bucket}"

    def _key(self, artifact_id: str) -> str:
        return f"{self.prefix}/{artifact_id}" if self.prefix else artifact_id

    def open_reader(self, artifact_id: str) -> BinaryIO:
        return super().open_reader(self._key(artifact_id))

    def write(self, artifact_id: str, content_body: BinaryIO) -> None:
        super().write(self._key(artifact_id), content_body)

    def remove(self, artifact_id: str) -> None:
        super().remove(self._key(artifact_id))

    def check(self) -> None:
        """The bucket exists and our credentials may use it: else one line saying which."""
        import botocore.exceptions

        try:
            self.client.head_bucket(Bucket=self.bucket)
        except botocore.exceptions.NoCredentialsError:
            raise ArtifactStoreError(
                f"no credentials for {self.url}: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY "
                "(or boto3's config files)"
            ) from None
        except botocore.exceptions.ClientError as error:
            code = str(error.response.get("Error", {}).get("Code", ""))
            if code in ("404", "NoSuchBucket"):
                raise ArtifactStoreError(f"the bucket of {self.url} does not exist at {self.endpoint}") from None
            if code in ("403", "AccessDenied", "InvalidAccessKeyId", "SignatureDoesNotMatch"):
                raise ArtifactStoreError(
                    f"{self.endpoint} refused the credentials for {self.url} (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY)"
                ) from None
            raise ArtifactStoreError(f"cannot use {self.url} at {self.endpoint}: {error}") from None
        except botocore.exceptions.BotoCoreError as error:  # unreachable endpoint, bad endpoint URL
            raise ArtifactStoreError(f"cannot reach {self.url} at {self.endpoint}: {error}") from None

    @property
    def endpoint(self) -> str:
        return self.client.meta.endpoint_url


ArtifactStore = WholeFileArtifactStore | S3ArtifactStore


def store_errors() -> tuple[type[BaseException], ...]:
    """What a store's reads and writes raise when the artifact is missing or the disk or the object
    store fails them."""
    local = (OSError, ArtifactNotFound)
    try:
        import boto3.exceptions
        import botocore.exceptions
    except ImportError:
        return local
    return *local, boto3.exceptions.Boto3Error, botocore.exceptions.BotoCoreError, botocore.exceptions.ClientError


def artifacts_url(given: str | None, recorded: str | None, home: Path) -> str:
    """The store a command uses: --artifacts, else $SWIFTDIFF_ARTIFACTS, else the study's record,
    else HOME/artifacts."""
    return given or os.environ.get(ARTIFACTS_ENV) or recorded or (home / "artifacts").resolve().as_uri()


def checked_url(url: str) -> str:
    """`url` if it names a store this project can open, refused in one line otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("file", "s3"):
        raise ArtifactStoreError(f"artifact store {url!r}: use file:///PATH or s3://BUCKET/PREFIX")
    if parts.username or parts.password:
        raise ArtifactStoreError("an artifact URL must not hold a credential: give it to boto3 (AWS_ACCESS_KEY_ID ...)")
    if parts.scheme == "s3" and not parts.hostname:
        raise ArtifactStoreError(f"artifact store {url!r} names no bucket: use s3://BUCKET/PREFIX")
    if parts.scheme == "file" and (parts.netloc not in ("", "localhost") or not parts.path):
        raise ArtifactStoreError(f"artifact store {url!r}: a folder is file:///ABSOLUTE/PATH")
    return url


def open_artifact_store(url: str) -> ArtifactStore:
    parts = urlsplit(checked_url(url))
    if parts.scheme == "s3":
        return S3ArtifactStore(parts.netloc, parts.path)
    return WholeFileArtifactStore(Path(unquote(parts.path)))


def study_artifacts(record: StudyRecord, home: Path, given: str | None = None) -> ArtifactStore:
    """The artifact store of the study whose record is `record`, as this host reaches it."""
    return open_artifact_store(artifacts_url(given, record.artifacts, home))


def dashboard_artifacts(records: list[StudyRecord], where: str, home: Path, given: str | None = None) -> ArtifactStore:
    """The one store the dashboard serves: --artifacts, else $SWIFTDIFF_ARTIFACTS, else the one
    the storage's studies (their `records`) record, else HOME/artifacts; studies recording
    different ones must be told apart with --artifacts."""
    recorded = {record.artifacts for record in records if record.artifacts}
    if len(recorded) > 1 and not (given or os.environ.get(ARTIFACTS_ENV)):
        raise ArtifactStoreError(
            f"the studies of {where} record {len(recorded)} artifact stores ({', '.join(sorted(recorded))}): "
            "choose one with --artifacts"
        )
    return open_artifact_store(artifacts_url(given, next(iter(recorded), None), home))


TEACHER_INDEX = "files.json"  # written last: an entry is published once its index is


def teacher_files() -> tuple[str, ...]:
    """The files of a cached teacher entry (imported here, not at the top: the teacher package
    brings torch, which the commands that train nothing do without)."""
    from swiftdiff.teachers.entry import MANIFEST, ONE_STEP, VALIDATION

    return MANIFEST, ONE_STEP, VALIDATION


def teacher_prefix(key: str) -> str:
    return f"teachers/{key}"


def publish_teacher(folder: Path, key: str, store: ArtifactStore) -> None:
    """Put the cached teacher entry in `folder` into an object store, so hosts without it fetch it:
    its files, then an index of their SHA-256 digests. A folder store needs none: its hosts share
    a disk, and the home with it."""
    if not isinstance(store, S3ArtifactStore):
        return
    digests = {name: file_digest(folder / name) for name in teacher_files()}
    try:
        for name in teacher_files():
            with (folder / name).open("rb") as file:
                store.write(f"{teacher_prefix(key)}/{name}", file)
        store.write(f"{teacher_prefix(key)}/{TEACHER_INDEX}", io.BytesIO(json.dumps(digests).encode()))
    except store_errors() as error:
        raise ArtifactStoreError(f"cannot publish the teacher {key} to {store.url}: {one_line(error)}") from None


def fetch_teacher(key: str, store: ArtifactStore, root: Path) -> Path:
    """The teacher entry `key` fetched from `store` into `root` (HOME/teachers) once: every file
    checked against the published digests in a scratch folder that becomes the entry only when all
    hold, so a damaged or partial download leaves nothing behind (and the next attempt starts over).
    Returns the entry's folder."""
    if not isinstance(store, S3ArtifactStore):
        raise ArtifactStoreError(f"the teacher {key} is not in {root}, and {store.url} holds no teachers")
    target = root / key
    root.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".fetch-{key}-", dir=root))
    try:
        try:
            digests = json.loads(store.open_reader(f"{teacher_prefix(key)}/{TEACHER_INDEX}").read())
            for name in teacher_files():
                with store.open_reader(f"{teacher_prefix(key)}/{name}") as body, (scratch / name).open("wb") as file:
                    shutil.copyfileobj(body, file)
        except ArtifactNotFound:
            raise ArtifactStoreError(f"the teacher {key} is neither in {root} nor in {store.url}") from None
        except (*store_errors(), ValueError) as error:
            raise ArtifactStoreError(f"cannot fetch the teacher {key} from {store.url}: {one_line(error)}") from None
        for name in teacher_files():
            if not isinstance(digests, dict) or file_digest(scratch / name) != digests.get(name):
                raise ArtifactStoreError(
                    f"the teacher {key} fetched from {store.url} is damaged or partial ({name} does not match its "
                    "published digest): nothing was kept; the next try fetches it again"
                )
        scratch.rename(target)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return target


def file_digest(path: Path) -> str:
    with path.open("rb") as file:
        return hashlib.file_digest(file, "sha256").hexdigest()


def one_line(error: BaseException) -> str:
    return str(error).splitlines()[0] if str(error) else type(error).__name__
