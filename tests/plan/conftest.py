from tests.llm.conftest import *  # noqa: F403
from tests.llm.conftest import api_key, llm_server

__all__ = ["api_key", "llm_server"]
