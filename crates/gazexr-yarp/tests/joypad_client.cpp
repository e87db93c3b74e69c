// YARP's own JoypadControlClient against a joypad server, for the
// real-peer test (tests/joypad_stock_client.rs builds and runs this).
//
// Usage: joypad_client LOCAL REMOTE SECONDS
// Prints one `counts ...` line once the device is open, then every 20 ms
// a `values ...` line: the buttons, the axes and the sticks' DoFs as the
// client reads them (`nan` where a read fails), until SECONDS have passed
// or stdin closes.

#include <yarp/dev/IJoypadController.h>
#include <yarp/dev/PolyDriver.h>
#include <yarp/os/Network.h>
#include <yarp/os/Property.h>
#include <yarp/os/Time.h>
#include <yarp/sig/Vector.h>

#include <poll.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

// Whether stdin has closed (the test's way to stop us cleanly).
static bool stdin_closed()
{
    pollfd p{0, POLLIN, 0};
    if (poll(&p, 1, 0) <= 0) {
        return false;
    }
    char buf[64];
    return read(0, buf, sizeof buf) <= 0;
}

int main(int argc, char** argv)
{
    if (argc != 4) {
        std::fprintf(stderr, "usage: %s LOCAL REMOTE SECONDS\n", argv[0]);
        return 2;
    }
    yarp::os::Network network;
    yarp::os::Property options;
    options.put("device", "JoypadControlClient");
    options.put("local", argv[1]);
    options.put("remote", argv[2]);
    yarp::dev::PolyDriver driver;
    if (!driver.open(options)) {
        std::printf("open-failed\n");
        std::fflush(stdout);
        return 1;
    }
    yarp::dev::IJoypadController* joypad = nullptr;
    if (!driver.view(joypad) || joypad == nullptr) {
        std::printf("no-interface\n");
        std::fflush(stdout);
        return 1;
    }
    unsigned int buttons = 0, axes = 0, sticks = 0, hats = 0, trackballs = 0, touch = 0;
    bool ok = joypad->getButtonCount(buttons) && joypad->getAxisCount(axes)
        && joypad->getStickCount(sticks) && joypad->getHatCount(hats)
        && joypad->getTrackballCount(trackballs) && joypad->getTouchSurfaceCount(touch);
    std::string dofs;
    for (unsigned int i = 0; i < sticks; ++i) {
        unsigned int dof = 0;
        ok = ok && joypad->getStickDoF(i, dof);
        dofs += (i ? "," : "") + std::to_string(dof);
    }
    std::printf("counts ok=%d buttons=%u axes=%u sticks=%u dofs=%s hats=%u trackballs=%u touch=%u\n",
                ok ? 1 : 0, buttons, axes, sticks, dofs.c_str(), hats, trackballs, touch);
    std::fflush(stdout);

    // The stock client's getStick reads its buffer unchecked: called
    // before the first stick message arrives it reads out of bounds. Wait
    // for the other streams to deliver, then one more period or ten.
    const double first_by = yarp::os::Time::now() + 5.0;
    float button = 0;
    double axis = 0;
    while ((buttons > 0 && !joypad->getButton(0, button)) || (axes > 0 && !joypad->getAxis(0, axis))) {
        if (yarp::os::Time::now() > first_by) {
            std::printf("no-stream\n");
            std::fflush(stdout);
            driver.close();
            return 1;
        }
        yarp::os::Time::delay(0.005);
    }
    yarp::os::Time::delay(0.1);

    const double until = yarp::os::Time::now() + std::atof(argv[3]);
    while (yarp::os::Time::now() < until && !stdin_closed()) {
        std::string line = "values";
        for (unsigned int i = 0; i < buttons; ++i) {
            float v = NAN;
            if (!joypad->getButton(i, v)) {
                v = NAN;
            }
            line += " " + std::to_string(v);
        }
        line += " |";
        for (unsigned int i = 0; i < axes; ++i) {
            double v = NAN;
            if (!joypad->getAxis(i, v)) {
                v = NAN;
            }
            line += " " + std::to_string(v);
        }
        line += " |";
        for (unsigned int i = 0; i < sticks; ++i) {
            yarp::sig::Vector v;
            if (joypad->getStick(i, v, yarp::dev::IJoypadController::JypCtrlcoord_CARTESIAN)) {
                for (size_t j = 0; j < v.size(); ++j) {
                    line += " " + std::to_string(v[j]);
                }
            } else {
                line += " nan";
            }
        }
        if (std::printf("%s\n", line.c_str()) < 0 || std::fflush(stdout) != 0) {
            break;
        }
        yarp::os::Time::delay(0.02);
    }
    driver.close();
    return 0;
}
