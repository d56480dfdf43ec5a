/*
 * The svd-hanus controller for the limb's firmware (firmware/, REFERENCE mode).
 * Generated: do not edit. Regenerate with:
 *   daq export controller -c svd-hanus --kp 2 --ki 1.5 --rate 100 --pi-form standard --plant-units si --plant-axes lab --discretisation tustin --input-limit 1
 * by daq 0.1.0, control 0.10.2, numpy 2.4.6.
 *
 *   e = r - y;  u_c = C v + D e;  u = N(u_c);  v <- A v + B e + H (u_a - u_c)
 *
 * r, y in degrees (yaw, pitch); u in duty (u1, u2), N the saturation below, u_a the
 * command applied. Every number reads back as the double the host computed.
 * The settings and their provenance (controllers' describe()):
 *
 *   {
 *     "anti_windup": "hanus",
 *     "discrete": {
 *       "A": [
 *         [
 *           1.0,
 *           0.0
 *         ],
 *         [
 *           0.0,
 *           1.0
 *         ]
 *       ],
 *       "B": [
 *         [
 *           0.0011457553285366265,
 *           0.002453729436485339
 *         ],
 *         [
 *           0.0011457553285366268,
 *           -0.002453729436485339
 *         ]
 *       ],
 *       "C": [
 *         [
 *           1.0,
 *           0.0
 *         ],
 *         [
 *           0.0,
 *           1.0
 *         ]
 *       ],
 *       "D": [
 *         [
 *           0.07695656623337674,
 *           0.1648088271505986
 *         ],
 *         [
 *           0.07695656623337677,
 *           -0.1648088271505986
 *         ]
 *       ],
 *       "H": [
 *         [
 *           0.014888337468982632,
 *           -1.4708128411825626e-18
 *         ],
 *         [
 *           -1.8071542249817574e-19,
 *           0.01488833746898263
 *         ]
 *       ]
 *     },
 *     "discretisation": "tustin",
 *     "input_limit": 1.0,
 *     "ki": 1.5,
 *     "kp": 2.0,
 *     "law": "u = l(s) * M * e",
 *     "mixing_matrix": [
 *       [
 *         0.038191844284554216,
 *         0.08179098121617796
 *       ],
 *       [
 *         0.03819184428455422,
 *         -0.08179098121617796
 *       ]
 *     ],
 *     "name": "svd-hanus",
 *     "pi_form": "standard",
 *     "pi_law": "kp*(1 + ki/s)",
 *     "plant": {
 *       "axes": "lab",
 *       "columns": [
 *         "u1",
 *         "u2"
 *       ],
 *       "geometry": {
 *         "arm_x_m": 0.006,
 *         "arm_y_m": 0.002,
 *         "length_m": 0.09355,
 *         "section_long_m": 0.0164,
 *         "section_short_m": 0.008,
 *         "youngs_modulus_pa": 792500.0
 *       },
 *       "matrix_deg_per_unit": [
 *         [
 *           13.091800340268277,
 *           13.091800340268277
 *         ],
 *         [
 *           6.113143436664161,
 *           -6.113143436664161
 *         ]
 *       ],
 *       "rows": [
 *         "yaw",
 *         "pitch"
 *       ],
 *       "units": "si"
 *     },
 *     "rate_hz": 100.0,
 *     "saturation": "preserve_direction",
 *     "svd": {
 *       "U": [
 *         [
 *           -1.0,
 *           -5.551115123125783e-17
 *         ],
 *         [
 *           -1.1832815159980013e-16,
 *           0.9999999999999999
 *         ]
 *       ],
 *       "V": [
 *         [
 *           -0.7071067811865476,
 *           0.7071067811865475
 *         ],
 *         [
 *           -0.7071067811865475,
 *           -0.7071067811865476
 *         ]
 *       ],
 *       "sigma": [
 *         18.5146015970881,
 *         8.645290356862528
 *       ]
 *     }
 *   }
 */
#ifndef DAQ_CONTROLLER_HEADER
#define DAQ_CONTROLLER_HEADER

#define DAQ_CONTROLLER_NAME "svd-hanus"
#define DAQ_CONTROLLER_RATE_MILLIHZ 100000u
#define DAQ_CONTROLLER_KP_MILLI 2000
#define DAQ_CONTROLLER_KI_MILLI 1500
#define DAQ_CONTROLLER_PI_FORM "standard"
#define DAQ_CONTROLLER_DISCRETISATION "tustin"
#define DAQ_CONTROLLER_INPUT_LIMIT 1.0
#define DAQ_CONTROLLER_SATURATION FW_SATURATION_PRESERVE_DIRECTION
#define DAQ_CONTROLLER_ANTI_WINDUP 1
#define DAQ_CONTROLLER_A {{1.0, 0.0}, {0.0, 1.0}}
#define DAQ_CONTROLLER_B {{0.0011457553285366265, 0.002453729436485339}, {0.0011457553285366268, -0.002453729436485339}}
#define DAQ_CONTROLLER_C {{1.0, 0.0}, {0.0, 1.0}}
#define DAQ_CONTROLLER_D {{0.07695656623337674, 0.1648088271505986}, {0.07695656623337677, -0.1648088271505986}}
#define DAQ_CONTROLLER_H {{0.014888337468982632, -1.4708128411825626e-18}, {-1.8071542249817574e-19, 0.01488833746898263}}
#define DAQ_CONTROLLER_SETTINGS "{\"anti_windup\":\"hanus\",\"discrete\":{\"A\":[[1.0,0.0],[0.0,1.0]],\"B\":[[0.0011457553285366265,0.002453729436485339],[0.0011457553285366268,-0.002453729436485339]],\"C\":[[1.0,0.0],[0.0,1.0]],\"D\":[[0.07695656623337674,0.1648088271505986],[0.07695656623337677,-0.1648088271505986]],\"H\":[[0.014888337468982632,-1.4708128411825626e-18],[-1.8071542249817574e-19,0.01488833746898263]]},\"discretisation\":\"tustin\",\"input_limit\":1.0,\"ki\":1.5,\"kp\":2.0,\"law\":\"u = l(s) * M * e\",\"mixing_matrix\":[[0.038191844284554216,0.08179098121617796],[0.03819184428455422,-0.08179098121617796]],\"name\":\"svd-hanus\",\"pi_form\":\"standard\",\"pi_law\":\"kp*(1 + ki/s)\",\"plant\":{\"axes\":\"lab\",\"columns\":[\"u1\",\"u2\"],\"geometry\":{\"arm_x_m\":0.006,\"arm_y_m\":0.002,\"length_m\":0.09355,\"section_long_m\":0.0164,\"section_short_m\":0.008,\"youngs_modulus_pa\":792500.0},\"matrix_deg_per_unit\":[[13.091800340268277,13.091800340268277],[6.113143436664161,-6.113143436664161]],\"rows\":[\"yaw\",\"pitch\"],\"units\":\"si\"},\"rate_hz\":100.0,\"saturation\":\"preserve_direction\",\"svd\":{\"U\":[[-1.0,-5.551115123125783e-17],[-1.1832815159980013e-16,0.9999999999999999]],\"V\":[[-0.7071067811865476,0.7071067811865475],[-0.7071067811865475,-0.7071067811865476]],\"sigma\":[18.5146015970881,8.645290356862528]}}"

#endif
