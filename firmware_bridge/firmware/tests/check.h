/* check.h - a minimal test runner for the host-built C unit tests: CHECK()
 * records a pass or a failure (with file:line and the expression) and
 * check_summary() prints "N passed, M failed" and gives the exit code. */
#ifndef VPG_CHECK_H
#define VPG_CHECK_H

#include <stdio.h>

extern unsigned check_passed;
extern unsigned check_failed;

#define CHECK(cond)                                                              \
    do {                                                                         \
        if (cond) {                                                              \
            check_passed++;                                                      \
        } else {                                                                 \
            check_failed++;                                                      \
            fprintf(stderr, "FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);      \
        }                                                                        \
    } while (0)

#define CHECK_EQ(a, b)                                                           \
    do {                                                                         \
        unsigned long long va_ = (unsigned long long)(a);                        \
        unsigned long long vb_ = (unsigned long long)(b);                        \
        if (va_ == vb_) {                                                        \
            check_passed++;                                                      \
        } else {                                                                 \
            check_failed++;                                                      \
            fprintf(stderr, "FAIL %s:%d: %s == %s (%llu != %llu)\n", __FILE__,   \
                    __LINE__, #a, #b, va_, vb_);                                 \
        }                                                                        \
    } while (0)

int check_summary(void);

#endif
