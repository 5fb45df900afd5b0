/* main.c - runs the C unit tests: vectors file path as the only argument. */
#include <stdio.h>

#include "check.h"
#include "tests.h"

unsigned check_passed;
unsigned check_failed;

int check_summary(void)
{
    printf("%u passed, %u failed\n", check_passed, check_failed);
    return check_failed ? 1 : 0;
}

int main(int argc, char **argv)
{
    const char *vectors = argc > 1 ? argv[1] : "../vectors/vectors.txt";
    int n = test_vectors(vectors);
    printf("vectors: %d lines checked from %s\n", n, vectors);
    test_codec();
    test_core();
    test_output();
    test_ack_mask();
    test_ack_repeat();
    return check_summary();
}
