"""lzbench.nn"""
