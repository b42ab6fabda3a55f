"""fbl-drake: learn feedback-linearizing controllers for roughly known plants in Drake."""

__version__ = "0.1.0"
