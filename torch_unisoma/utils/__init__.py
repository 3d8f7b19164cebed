r"""Small helpers the package's modules share."""
from .atomic import atomic_path
from .checks import check_positive_ints
from .fingerprint import code_fingerprint
from .lock import RunFolderInUse, run_lock
from .memory import release_freed_memory
from .progress import progress_bar

__all__ = ["atomic_path", "check_positive_ints", "code_fingerprint", "progress_bar", "release_freed_memory",
           "run_lock", "RunFolderInUse"]
