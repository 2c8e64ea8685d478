"""evtjax: how often do the Extended Voting Theorems and the modified ZMTEP hold?"""

__version__ = "0.1.0"
