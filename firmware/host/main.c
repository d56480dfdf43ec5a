/*
 * daq-limb: the firmware core on a pseudo-terminal, a real limb for the daq tools.
 *
 * The simulated limb behind it is daq's own model, run by a small Python process
 * (sim_limb.py) over a pipe: the same physics, sensor and link delays the Python emulator
 * uses, so the two firmwares can be compared on one limb. Prints the pty's path on stdout;
 * then `daq run --driver serial --port PATH` talks to the compiled firmware. SIGINT or
 * SIGTERM switch the coils off and stop it.
 */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "daq_fw.h"

#ifndef FW_SIM_LIMB_SCRIPT
#define FW_SIM_LIMB_SCRIPT "sim_limb.py"
#endif

typedef struct {
    FILE *to_limb;
    FILE *from_limb;
    pid_t limb;
    int master;
    struct timespec boot;
    uint32_t last_sequence;
    bool have_sequence;
    unsigned long tx_overflow;
    bool limb_failed;
} host;

static volatile sig_atomic_t stopping = 0;

static void on_signal(int signum) {
    (void)signum;
    stopping = 1;
}

static uint32_t host_millis(void *context) {
    host *h = context;
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    int64_t ms = (int64_t)(now.tv_sec - h->boot.tv_sec) * 1000 +
                 (now.tv_nsec - h->boot.tv_nsec) / 1000000;
    return (uint32_t)ms;
}

static void limb_failed(host *h, const char *what) {
    if (!h->limb_failed) {
        fprintf(stderr, "error: the simulated limb process %s; stopping\n", what);
    }
    h->limb_failed = true;
    stopping = 1;
}

static void host_set_pwm(void *context, int16_t u1, int16_t u2) {
    host *h = context;
    if (h->limb_failed) {
        return;
    }
    if (fprintf(h->to_limb, "u %" PRIu32 " %d %d\n", host_millis(h), u1, u2) < 0 ||
        fflush(h->to_limb) != 0) {
        limb_failed(h, "stopped taking commands");
    }
}

static bool host_read_sensor(void *context, fw_sample *sample) {
    host *h = context;
    char line[128];
    unsigned long sequence = 0, time_us = 0;
    int yaw = FW_ANGLE_INVALID, pitch = FW_ANGLE_INVALID;
    if (h->limb_failed) {
        return false;
    }
    if (fprintf(h->to_limb, "s %" PRIu32 "\n", host_millis(h)) < 0 || fflush(h->to_limb) != 0 ||
        fgets(line, sizeof line, h->from_limb) == NULL ||
        sscanf(line, "%lu %lu %d %d", &sequence, &time_us, &yaw, &pitch) != 4) {
        limb_failed(h, "stopped answering");
        return false;
    }
    sample->time_us = (uint32_t)time_us;
    sample->yaw = (int16_t)yaw;
    sample->pitch = (int16_t)pitch;
    bool fresh = !h->have_sequence || (uint32_t)sequence != h->last_sequence;
    h->have_sequence = true;
    h->last_sequence = (uint32_t)sequence;
    return fresh;
}

static void host_write(void *context, const uint8_t *data, size_t length) {
    host *h = context;
    ssize_t written = write(h->master, data, length);
    if (written < 0 || (size_t)written < length) {
        h->tx_overflow++; /* nobody is reading the port and its buffer is full */
    }
}

static int start_limb(host *h, const char *python, const char *script, const char *seed,
                      const char *plant, uint16_t *sensor_hz) {
    int down[2], up[2];
    if (pipe(down) != 0 || pipe(up) != 0) {
        perror("error: cannot make the pipes to the simulated limb");
        return -1;
    }
    pid_t pid = fork();
    if (pid < 0) {
        perror("error: cannot start the simulated limb");
        return -1;
    }
    if (pid == 0) {
        dup2(down[0], STDIN_FILENO);
        dup2(up[1], STDOUT_FILENO);
        close(down[0]);
        close(down[1]);
        close(up[0]);
        close(up[1]);
        if (plant) {
            execlp(python, python, script, "--seed", seed, "--plant", plant, (char *)NULL);
        } else {
            execlp(python, python, script, "--seed", seed, (char *)NULL);
        }
        _exit(127); /* the parent says so, in one line */
    }
    close(down[0]);
    close(up[1]);
    h->limb = pid;
    h->to_limb = fdopen(down[1], "w");
    h->from_limb = fdopen(up[0], "r");
    char line[512];
    unsigned hz = 0;
    if (!h->to_limb || !h->from_limb || fgets(line, sizeof line, h->from_limb) == NULL) {
        fprintf(stderr,
                "error: the simulated limb did not start: could not run %s %s (is --python a "
                "Python with daq installed?)\n",
                python, script);
        return -1;
    }
    if (strncmp(line, "error ", 6) == 0) {
        fprintf(stderr, "error: the simulated limb did not start: %s", line + 6);
        return -1;
    }
    if (sscanf(line, "ready %u", &hz) != 1 || hz == 0 || hz > 1000) {
        fprintf(stderr, "error: the simulated limb (%s) said %s", script, line);
        return -1;
    }
    *sensor_hz = (uint16_t)hz;
    return 0;
}

static void stop_limb(host *h) {
    if (h->to_limb) {
        fclose(h->to_limb); /* end of its input: it exits */
        h->to_limb = NULL;
    }
    if (h->from_limb) {
        fclose(h->from_limb);
        h->from_limb = NULL;
    }
    if (h->limb > 0) {
        waitpid(h->limb, NULL, 0);
        h->limb = 0;
    }
}

static void usage(void) {
    fprintf(stderr,
            "usage: daq-limb [--python PY] [--limb-script PATH] [--seed N] [--plant JSON]\n"
            "                [--link PATH]\n");
}

int main(int argc, char **argv) {
    const char *python = getenv("DAQ_PYTHON") ? getenv("DAQ_PYTHON") : "python3";
    const char *script = FW_SIM_LIMB_SCRIPT, *seed = "0", *plant = NULL, *link = NULL;
    for (int i = 1; i < argc; i++) {
        const char *value = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(argv[i], "-h") == 0 || strcmp(argv[i], "--help") == 0) {
            usage();
            return 0;
        }
        if (!value) {
            fprintf(stderr, "error: %s needs a value\n", argv[i]);
            return 2;
        }
        if (strcmp(argv[i], "--python") == 0) {
            python = value;
        } else if (strcmp(argv[i], "--limb-script") == 0) {
            script = value;
        } else if (strcmp(argv[i], "--seed") == 0) {
            char *end;
            strtol(value, &end, 10);
            if (*value == '\0' || *end != '\0') {
                fprintf(stderr, "error: --seed must be a whole number, got %s\n", value);
                return 2;
            }
            seed = value;
        } else if (strcmp(argv[i], "--plant") == 0) {
            plant = value;
        } else if (strcmp(argv[i], "--link") == 0) {
            link = value;
        } else {
            fprintf(stderr, "error: unknown option %s\n", argv[i]);
            usage();
            return 2;
        }
        i++;
    }
    signal(SIGPIPE, SIG_IGN);
    struct sigaction action;
    memset(&action, 0, sizeof action);
    action.sa_handler = on_signal;
    sigaction(SIGINT, &action, NULL);
    sigaction(SIGTERM, &action, NULL);

    if (link) {
        struct stat existing;
        if (lstat(link, &existing) == 0 && !S_ISLNK(existing.st_mode)) {
            fprintf(stderr, "error: --link %s exists and is not a symlink; choose another\n",
                    link);
            return 1;
        }
    }
    host h;
    memset(&h, 0, sizeof h);
    clock_gettime(CLOCK_MONOTONIC, &h.boot);
    fw_board board = {&h, host_set_pwm, host_read_sensor, host_write, host_millis, 100};
    if (start_limb(&h, python, script, seed, plant, &board.sensor_hz) != 0) {
        stop_limb(&h);
        return 1;
    }
    int slave;
    if (openpty(&h.master, &slave, NULL, NULL, NULL) != 0) {
        perror("error: cannot make the pseudo-terminal");
        stop_limb(&h);
        return 1;
    }
    struct termios raw;
    for (int k = 0; k < 2; k++) { /* raw both ways, as a USB CDC ACM port is */
        int fd = k ? slave : h.master;
        tcgetattr(fd, &raw);
        cfmakeraw(&raw);
        tcsetattr(fd, TCSANOW, &raw);
    }
    fcntl(h.master, F_SETFL, fcntl(h.master, F_GETFL) | O_NONBLOCK);
    const char *path = ttyname(slave);
    if (link) {
        unlink(link); /* a stale link from an earlier run (checked above: never a file) */
        if (symlink(path, link) != 0) {
            fprintf(stderr, "error: cannot make --link %s: %s\n", link, strerror(errno));
            stop_limb(&h);
            return 1;
        }
    }
    printf("%s\n", path);
    fflush(stdout);
    fprintf(stderr,
            "firmware limb (C core %d.%d, protocol v%d) on %s; run: daq run --driver serial "
            "--port %s   (Ctrl-C stops)\n",
            FW_VERSION_MAJOR, FW_VERSION_MINOR, FW_PROTOCOL_VERSION, path, link ? link : path);

    static fw_core fw;
    fw_init(&fw, &board);
    while (!stopping) {
        fd_set ready;
        FD_ZERO(&ready);
        FD_SET(h.master, &ready);
        struct timeval step = {0, 1000}; /* look at the port and the limb every millisecond */
        int n = select(h.master + 1, &ready, NULL, NULL, &step);
        if (n < 0 && errno != EINTR) {
            perror("error: select");
            break;
        }
        if (n > 0 && FD_ISSET(h.master, &ready)) {
            uint8_t buffer[4096];
            ssize_t got = read(h.master, buffer, sizeof buffer);
            if (got > 0) {
                fw_rx(&fw, buffer, (size_t)got);
            }
        }
        fw_poll(&fw);
    }
    fw_disconnected(&fw); /* the coils off, whatever the host did */
    int16_t applied[2];
    fw_get_applied(&fw, applied);
    const fw_stats *s = fw_get_stats(&fw);
    fprintf(stderr,
            "firmware stopped: sessions %" PRIu32 ", frames received %" PRIu32 " (bad %" PRIu32
            "), sent %" PRIu32 ", commands %" PRIu32 ", watchdog trips %" PRIu32 ", stops %" PRIu32
            ", session timeouts %" PRIu32 ", thermal cuts %" PRIu32 ", tx overflow %lu; PWM at "
            "exit: %s\n",
            s->sessions, s->rx_frames, s->rx_bad_frames, s->tx_frames, s->commands,
            s->watchdog_trips,
            s->stops, s->session_timeouts, s->thermal_cuts, h.tx_overflow,
            applied[0] == 0 && applied[1] == 0 ? "off" : "ON");
    if (link) {
        unlink(link);
    }
    close(slave);
    close(h.master);
    stop_limb(&h);
    return h.limb_failed ? 1 : 0;
}
